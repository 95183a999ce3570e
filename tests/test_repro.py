"""`l2g-exp repro --profile`: a profile's experiment swaps in its own dvc.lock and metrics file
and puts the workspace's params.yaml, dvc.lock and metrics file back, whatever happens; DVC's
warnings about outputs not in the lock yet become one line; profiles have folders of their
own."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from l2g.config import ConfigError
from l2g.params import load_config
from l2g.repro import DvcWarnings, profile_workspace, results_folder

ROOT = Path(__file__).resolve().parents[1]


def workspace(tmp_path: Path) -> Path:
    shutil.copy(ROOT / "params.yaml", tmp_path / "params.yaml")
    shutil.copytree(ROOT / "profiles", tmp_path / "profiles")
    (tmp_path / "dvc.lock").write_text("schema: '2.0'\nstages: {default: {}}\n")
    return tmp_path / "params.yaml"


def test_every_profile_has_folders_of_its_own() -> None:
    default = load_config(ROOT / "params.yaml").paths
    assert (default.data, default.reports) == ("data", "reports")
    for name in ("smoke", "cpu-full", "paper"):
        paths = load_config(ROOT / "params.yaml", name).paths
        assert paths.data == f"data/profiles/{name}" and paths.reports == f"reports/profiles/{name}"


def test_a_profile_sharing_the_defaults_folders_is_refused(tmp_path: Path) -> None:
    mine = tmp_path / "mine.yaml"
    mine.write_text("profile: mine\ntrain:\n  steps: 400\n")
    with pytest.raises(ConfigError, match="paths.data: data/profiles/mine"):
        load_config(ROOT / "params.yaml", mine)
    mine.write_text("profile: mine\npaths:\n  data: ../elsewhere\n  reports: reports/mine\n")
    with pytest.raises(ConfigError, match="inside the repository"):
        load_config(ROOT / "params.yaml", mine)


def test_the_workspace_is_put_back_and_the_profiles_lock_kept(tmp_path: Path) -> None:
    params = workspace(tmp_path)
    original = {p: p.read_bytes() for p in (params, tmp_path / "dvc.lock")}
    with profile_workspace(params, "smoke") as results:
        assert results == tmp_path / "reports" / "profiles" / "smoke"
        assert not (tmp_path / "dvc.lock").exists()  # the first run starts without a lock
        params.write_text(params.read_text() + "# the experiment's params\n")
        (tmp_path / "dvc.lock").write_text("schema: '2.0'\nstages: {smoke: {}}\n")
    assert {p: p.read_bytes() for p in original} == original
    assert "smoke: {}" in (results / "dvc.lock").read_text()
    assert (results / "params.yaml").read_text().endswith("# the experiment's params\n")
    with profile_workspace(params, "smoke"):  # the next run starts from the kept lock
        assert "smoke: {}" in (tmp_path / "dvc.lock").read_text()
    assert {p: p.read_bytes() for p in original} == original


def test_the_shared_metrics_file_is_the_profiles_during_its_run_only(tmp_path: Path) -> None:
    """reports/headline.json, DVC's metrics for every profile: the default's outside a
    profile's run; inside it, the profile's own copy once it has one (what its kept lock
    recorded), so DVC finds its report stage unchanged."""
    params = workspace(tmp_path)
    metrics = tmp_path / "reports" / "headline.json"
    metrics.parent.mkdir()
    metrics.write_text('{"l2g": 79.9}')
    with profile_workspace(params, "smoke") as results:
        assert metrics.read_text() == '{"l2g": 79.9}'  # a first run: the stage will write it
        metrics.write_text('{"l2g": 0.0}')  # the report stage, in the experiment
        (results / "headline.json").parent.mkdir(parents=True)
        (results / "headline.json").write_text('{"l2g": 0.0}')
        (tmp_path / "dvc.lock").write_text("schema: '2.0'\nstages: {smoke: {}}\n")
    assert metrics.read_text() == '{"l2g": 79.9}'
    with profile_workspace(params, "smoke"):
        assert metrics.read_text() == '{"l2g": 0.0}'
    assert metrics.read_text() == '{"l2g": 79.9}'


def test_dvcs_warnings_of_outputs_not_in_the_lock_become_one_line() -> None:
    out: list[bytes] = []
    warnings = DvcWarnings("smoke", out.append)
    lines = b"".join(
        f"WARNING: No file hash info found for '/r/data/profiles/smoke/{name}'. It won't be "
        "created.\n".encode()
        for name in ("runs/l2g-0", "synthetic/views", "eval/l2g-0")
    )
    stream = lines + b"Running stage 'objects@synthetic':\n> python stages/objects.py\n"
    stream += b"\rtrain l2g:  17%|##  | 1/6\rtrain l2g: 100%|####| 6/6\n"
    stream += b"WARNING: something else DVC says\n"
    for i in range(0, len(stream), 7):  # as a pipe delivers it, in pieces
        warnings.feed(stream[i : i + 7])
    warnings.close()
    text = b"".join(out).decode()
    assert warnings.count == 3 and "No file hash info found for '" not in text
    assert text.startswith("DVC: 3 outputs of profile smoke have no entry in its lock yet")
    assert text.count("\n") == 5  # the summary, then every other line as it came
    assert text.endswith(
        "Running stage 'objects@synthetic':\n> python stages/objects.py\n"
        "\rtrain l2g:  17%|##  | 1/6\rtrain l2g: 100%|####| 6/6\n"
        "WARNING: something else DVC says\n"
    )


def test_the_workspace_is_put_back_after_an_error(tmp_path: Path) -> None:
    params = workspace(tmp_path)
    original = {p: p.read_bytes() for p in (params, tmp_path / "dvc.lock")}
    with pytest.raises(KeyboardInterrupt), profile_workspace(params, "smoke"):
        (tmp_path / "dvc.lock").write_text("half-written")
        raise KeyboardInterrupt
    assert {p: p.read_bytes() for p in original} == original
    assert (results_folder(params, "smoke") / "dvc.lock").read_text() == "half-written"


def test_one_profile_run_at_a_time(tmp_path: Path) -> None:
    params = workspace(tmp_path)
    with profile_workspace(params, "smoke"):
        with pytest.raises(ConfigError, match="another"), profile_workspace(params, "cpu-full"):
            pass


def test_a_profile_extends_another_key_by_key(tmp_path: Path) -> None:
    params = workspace(tmp_path)
    (tmp_path / "profiles" / "mine.yaml").write_text(
        "extends: smoke\nprofile: mine\npaths: {data: data/profiles/mine, reports: "
        "reports/profiles/mine}\ntrain: {steps: 20}\n"
    )
    mine, smoke = load_config(params, "mine"), load_config(params, "smoke")
    assert mine.train.steps == 20 and mine.train.batch_size == smoke.train.batch_size
    assert mine.model == smoke.model and mine.profile == "mine"
    released, paper = load_config(params, "released"), load_config(params, "paper")
    assert released.model == paper.model and released.train == paper.train
    assert released.data.generate == () and set(released.data.released) == {"synthetic", "external"}
    (tmp_path / "profiles" / "a.yaml").write_text("extends: b\n")
    (tmp_path / "profiles" / "b.yaml").write_text("extends: a\n")
    with pytest.raises(ConfigError, match="circle"):
        load_config(params, "a")


def test_a_released_set_is_given_to_dvc_as_a_new_mapping(tmp_path: Path) -> None:
    """params.yaml's data.released is empty: `dvc exp run -S` must add its names (++)."""
    from l2g.repro import profile_overrides

    overrides = profile_overrides(workspace(tmp_path), "released")
    assert "data.generate=[]" in overrides
    assert (
        '++data.released={synthetic:{path:"released/ShapeNetSem-8",resolution:224,'
        'val_share:0.1,test_only:false},external:{path:"released/YCB-76",resolution:224,'
        "val_share:0.0,test_only:true}}"
    ) in overrides


def test_a_missing_released_folder_is_named_before_dvc_runs(tmp_path: Path) -> None:
    from l2g.repro import repro_command

    params = workspace(tmp_path)
    with pytest.raises(ConfigError, match=r"released/ShapeNetSem-8: no folder there for "
                       r"data.released.synthetic.path of profile released"):  # fmt: skip
        repro_command(params, "released")
    (tmp_path / "released" / "ShapeNetSem-8").mkdir(parents=True)
    (tmp_path / "released" / "YCB-76").mkdir()
    assert repro_command(params, "released")[:3] == ["dvc", "exp", "run"]


@pytest.mark.parametrize(
    "data, message",
    [
        ({"generate": ["synthetic", "shapenet"]}, "unknown set 'shapenet'"),
        ({"generate": ["synthetic"]}, r"\['external'\] neither made"),
        ({"released": {"synthetic": {"path": "x"}}}, "each set is made once"),
        (
            {"generate": ["synthetic"], "released": {"external": {"path": ""}}},
            "data.released.external.path: the folder",
        ),
        (
            {"generate": ["synthetic"], "released": {"external": {"path": "x", "val_share": 0.9}}},
            r"val_share must be in \[0, 0.5\]",
        ),
    ],  # fmt: skip
)
def test_each_set_is_made_or_imported_exactly_once(tmp_path: Path, data, message) -> None:
    import yaml

    params = workspace(tmp_path)
    mine = tmp_path / "mine.yaml"
    paths = {"data": "data/profiles/mine", "reports": "reports/profiles/mine"}
    mine.write_text(yaml.safe_dump({"profile": "mine", "paths": paths, "data": data}))
    with pytest.raises(ConfigError, match=message):
        load_config(params, mine)
