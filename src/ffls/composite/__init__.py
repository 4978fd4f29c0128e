"""Putting a captured object into another scene (paper section 7, figure 10).

Two captures of the same stage from the same camera — the object on a surface like the target
scene's, and that surface alone — are relit under a light map seen from the object's place in
the target scene, and added into a background image of that scene by differential rendering
(Debevec 1998, "Rendering synthetic objects into real scenes", section 5): inside the object's
matte the relit object, outside it ``background + (object − surface)``, so the object's shadow
and the light it bounces land on the background.

Modules: `ffls.composite.matte` (the matte from the two captures' photos),
`ffls.composite.differential` (the composite), `ffls.composite.hardlight` (a small bright
source's cast shadow placed between the captured directions by shadow carving,
``--hard-light carve``), `ffls.composite.align` (the checks that the two
captures and the background belong together) and `ffls.composite.pipeline` (all of it for two
capture folders, as ``ffls composite`` runs it).
"""

from ffls.composite.align import check_background, check_same_camera, check_same_stage
from ffls.composite.differential import differential_composite
from ffls.composite.matte import MatteResult, estimate_matte

__all__ = [
    "MatteResult",
    "check_background",
    "check_same_camera",
    "check_same_stage",
    "differential_composite",
    "estimate_matte",
]
