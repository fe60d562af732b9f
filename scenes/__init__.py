"""Real inputs: the generic anatomical model, skins (built-in MakeHuman bodies or user meshes)
and motion capture (BVH). Importing this package is cheap; heavy libraries load in submodules."""
