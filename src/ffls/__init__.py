"""ffls — the Free-form Light Stage (Masselus, Dutré & Anrys, 2002) as a toolkit.

The pipeline, one module per stage::

    radiometry → camera → spheres → lights → lightsfile
    envmap → weights → field → relight → report

`conventions` holds every coordinate formula; `capture` the ``ffls.toml`` manifest; `io` the
file formats. See ``docs/architecture.md``.
"""

__version__ = "0.1.0"
