"""What a person looks at besides reports/: MLflow in one place (tracker), the `l2g-exp ui`
dashboard (dashboard), Rerun recordings of clouds and grasps (recording) and looking at them
(viewer). It may import the shared core and data (the gripper's geometry, a cloud file);
never models, training, evaluation, studies, report, pipeline or cli.
"""
