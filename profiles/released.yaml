# The paper's chain on the authors' released data (REFERENCE.md, "Released layout";
# l2g/sets.py): GPNet's ShapeNetSem-8 is the set the models train, are validated and tested
# on (its train and test lists; the release has no validation list, so a tenth of the
# training list is held out), L2G's YCB-76 the unseen test set, every shape a test object,
# its clouds fed whole (L2G's YCB76_Data keeps the table and does not crop).
# Each is read by the import stage (import_released@synthetic, @external) in place of the
# objects, render and annotate stages; the rest of the chain is the paper profile's, at the
# paper's scale, for a GPU machine. The data cannot be downloaded here: put (or link) the two
# folders at released/ in the repository (git-ignored), or set the paths here.
extends: paper
profile: released
paths:
  data: data/profiles/released
  reports: reports/profiles/released
data:
  generate: []
  released:
    synthetic: {path: released/ShapeNetSem-8, resolution: 224, val_share: 0.1, test_only: false}
    external: {path: released/YCB-76, resolution: 224, val_share: 0.0, test_only: true, crop: false}
