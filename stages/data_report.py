"""DVC stage `data_report`: python stages/data_report.py (see dvc.yaml and l2g.pipeline)."""

from l2g.params import one_line_errors, stage_config
from l2g.pipeline.common import record_stage_modules
from l2g.pipeline.data import data_report


@one_line_errors
def main() -> None:
    record_stage_modules()
    config = stage_config("params.yaml")
    data_report(config.paths.data_root, config.paths.reports_root, config.profile)


if __name__ == "__main__":
    main()
