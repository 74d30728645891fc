"""The `official` model family: runs the ReMoS authors' released Lindy Hop weights.

Written from `../shared/official_compat/SPEC.md` (no code of the authors is used): the two
denoisers under the release's own state-dict key names (`networks`), the schedule, sampling
loop and arm guidance of the release (`diffusion`), the adapter that lets our sampler drive
them (`model`), the importer of the two released `.p` files (`importer`). The map from a CMU-style
actor onto the ReMoCap skeleton is rig math: `model_core.rig.skeleton_map`.
"""
