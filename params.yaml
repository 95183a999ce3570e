# The default profile: the whole chain on a 2-core CPU. Grouped by stage; every key is
# checked against l2g/config.py (an unknown or mistyped key is an error). Profiles in
# profiles/ override some of these keys. Lengths in metres, angles in degrees.
profile: default      # the name reports/ carry; each profile overrides it
objects:
  synthetic:          # procedural ShapeNetSem-8-like set (l2g/objects/procedural.py)
    categories: [bowl, bottle, mug, cylinder, cuboid, tissue_box, soda_can, toy_car]
    train: 8          # objects per category and split, split by instance
    val: 2
    test: 4           # drawn from generator ranges held out from training
    seed: 0
    density: 2.0      # kg/m^3: the GPNet simulator's mass = volume * 2000 * 0.001
  external:           # unseen meshes from pybullet_data, in stable resting poses
    count: 40         # source meshes
    max_poses: 2      # resting poses kept per mesh (each pose is one object)
    drops: 12         # random drops per mesh to find the resting poses
    drop_density: 500.0  # kg/m^3, realistic, used only to find resting poses
    density: 2.0
    seed: 0
render:
  views: 5
  width: 640
  height: 480
  fov_y_deg: 45.0
  elevation_deg: [20.0, 70.0]
  distance: [0.45, 0.6]
  noise_std: 0.0      # Gaussian depth noise along each ray
  seed: 0
annotate:
  candidates: 1000    # per object: antipodal contact pairs x pitch angles
  angles: 9           # pitch angles per pair over [0, 180] degrees
  mu: 0.5             # friction cone of the antipodal test
  max_width: 0.085
  enclosing_share: 0.5  # pairs whose second contact is where the normal line leaves the
                        # object for good (across a mug or bowl), the rest on the first
                        # opposite wall (rim pinches); identical on convex objects
  sim_mode: fast      # fast | faithful (the GPNet simulator's 1 mm closing steps)
  seed: 0
