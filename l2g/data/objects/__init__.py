"""Objects: procedural ShapeNetSem-8-like categories, external meshes, user meshes, and
the simulator models (URDF + convex collision parts) written for each of them."""
