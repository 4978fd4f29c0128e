"""Light directions from the spheres (the paper's section 5).

Detection of the spheres (:mod:`.detect`: the percentile image :mod:`.percentile`, the
candidates :mod:`.candidates` and their evidence :mod:`.evidence`) and their centre fit, eq. (1)
(:mod:`.spheres`: silhouette edges :mod:`.silhouette`, pixel footprints :mod:`.footprint`, the
sphere pixels and their normals :mod:`.sphere_pixels`); the per-sphere and joint light
fits, eq. (2) and figure 5 (:mod:`.model`); the shading calibration of the sphere centres
(:mod:`.calibration`); the capture driver with its caches and process pool (:mod:`.driver`);
coverage of the hemisphere (:mod:`.coverage`); the ``lights.json`` and ``.lp`` contract files
(:mod:`.lightsfile`); and the pictures of all of it (:mod:`.figures`).
"""
