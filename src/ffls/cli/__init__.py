"""The ``ffls`` command line: a thin layer of argument parsing and progress over the library."""
