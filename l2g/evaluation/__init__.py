"""Evaluation: a trained network's predictions on the test views, simulated and scored with
the paper's rule-based and simulation metrics, and the threshold calibration (evaluate); any
method's grasps scored by the same metrics (score); the validation points of a run as it
trains (plateau); a trained model as a grasp planner for a user's cloud (planner). It may
import the shared core, models, data and training (a checkpoint is rebuilt through it);
never studies, report, pipeline or cli.
"""
