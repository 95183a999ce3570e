"""Training: examples and batches from the data set (examples), what is computed once per
view and cached under data/cache (precompute), the networks from a profile's model section
(build), checkpoints and a network rebuilt from one (checkpoints), L2G's losses (losses),
DeCo's pretext pretraining (pretrain), and the one training loop with its schedule, resume and
MLflow logging (train). It may import the shared core, models, data and tracking; never
evaluation, studies, report, pipeline or cli (a validation point during training is given to
the loop as a callback by its caller).
"""
