"""DVC stage `data_report`: python stages/data_report.py (see dvc.yaml and l2g.pipeline)."""

from pathlib import Path

from l2g.config import load_config
from l2g.pipeline import data_report

if __name__ == "__main__":
    data_report(Path("data"), Path("reports"), load_config("params.yaml").profile)
