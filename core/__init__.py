"""Scan Planner core: view planning on a known mesh with numpy (and numba kernels where it is installed).

Modules, in pipeline order:

- `mesh`           validated target triangles
- `mesh_check`     real meshes cleaned (welds, flips, duplicates) and what was found; sheets marked two-sided
- `rough`          a rough model from a fine one: the settings, the weld and the noise along the normals
- `geometry`       exact point-triangle distances
- `sampling`       area-weighted, well-spread surface samples (a sheet on both sides)
- `sensors`        the three sensor models of the contract and their presets
- `candidates`     generalized viewpoints (normal offset, view sphere, tripod grid), rolled from the surface
- `raycast`        ray-caster interface; numpy and Embree backends
- `sparse`         the sparse boolean matrix (by column) and the run gather
- `feasible`       where a levelled tripod may stand: the feasible view octree (heights, clearance, volumes)
- `measurability`  the measurability matrix with patch culling and occlusion probes
- `occlusion`      (position, patch) blocks proven hidden behind one planar region
- `visibility_proofs`  (emitter, patch) segments proven free: empty far shafts, each sample's local clearance
- `distance_field` a lower bound of the distance to the mesh on a voxel grid; cones sphere-traced on it
- `triangle_tree`  an implicit bounding-sphere tree of the triangles, traversed for many queries at once
- `compiled`       the optional numba accelerator: detection, loading `kernels`, the wrappers
- `kernels`        the measurability's loops compiled (culling, pair tests, probes' proofs, clearance, shafts, rays)
- `simulate`       scans simulated on a fine model along the sensor's own pattern; PLY point clouds
- `verify`         verified coverage of a plan on a fine model, its progression and uncovered regions
- `icp`            point-to-plane ICP of simulated scans; the motions an overlap leaves free, in words
- `registration`   cross-correlation sigma and the registration graph
- `connecting`     views added between the components of the candidates' registration graph
- `covering/`      the covering solvers by name: greedy, registration-greedy, best, exact (its own index)
- `tour`           the views' route from a start, each next view registering with one taken before
- `walking`        walking distances and paths through an enclosure's free space at tripod height
- `stations`       the crew's table of stations (CSV)
- `plan`           the plan and its view-plan JSON (version 1)
- `figures`        views per polygon, the extended Gaussian image and the graph layout of the report
- `report_svg`, `report_page`  the report's plots (SVG) and its HTML page
- `budget`         the peak memory of a run, estimated and checked before it starts
- `pipeline`       settings and the whole run with progress and cancel

`core` never imports bpy or mathutils; Blender glue lives in `addon/`.
"""

__version__ = "0.1.0"
