import json
import tomllib

import pytest

from cmapsfm.core.errors import OptionsError, WorkspaceError
from cmapsfm.core.options import EnhanceOptions, load_config, resolve
from cmapsfm.core.workspace import Workspace


def test_defaults_are_the_papers():
    opts = EnhanceOptions()
    assert (opts.stretch, opts.clahe_tiles, opts.clahe_clip_limit) == ("minmax", 4, 2.0)


def test_precedence_defaults_config_environment_flags(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[enhance]\nclahe_tiles = 8\nclahe_clip_limit = 3\njpeg_quality = 80\n')
    config = load_config(cfg)
    env = {"CMAPSFM_ENHANCE_CLAHE_CLIP_LIMIT": "4.5", "CMAPSFM_ENHANCE_JPEG_QUALITY": "85"}
    opts = resolve("enhance", config, {"jpeg_quality": 90, "stretch": None}, environ=env)
    assert opts.clahe_tiles == 8          # config over default
    assert opts.clahe_clip_limit == 4.5   # environment over config
    assert opts.jpeg_quality == 90        # flag over environment
    assert opts.stretch == "minmax"       # a flag not given changes nothing


def test_yaml_config(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("enhance:\n  clahe_space: channels\n")
    assert resolve("enhance", load_config(cfg), environ={}).clahe_space == "channels"


@pytest.mark.parametrize("text, message", [
    ("[enhance]\nclahe_tile = 8\n", "unknown option 'clahe_tile'"),
    ("[enhanse]\n", "unknown stage [enhanse]"),
    ("[enhance]\nclahe_tiles = 'eight'\n", "must be int"),
    ("[enhance]\nstretch = 'log'\n", "must be one of minmax, percentile"),
    ("[enhance]\nclahe_tiles = 0\n", "clahe_tiles must be in 1..64"),
    ("[enhance\n", "not valid TOML"),
])
def test_bad_config_is_an_options_error(tmp_path, text, message):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    with pytest.raises(OptionsError, match=message.replace("[", r"\[")):
        resolve("enhance", load_config(cfg), environ={})


def test_unknown_environment_key():
    with pytest.raises(OptionsError, match="CMAPSFM_ENHANCE_TILES"):
        resolve("enhance", environ={"CMAPSFM_ENHANCE_TILES": "3"})


def test_workspace_records_source_and_refuses_misuse(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    ws = Workspace.create(tmp_path / "ws", images)
    assert json.loads((tmp_path / "ws" / "workspace.json").read_text())["source"] == str(images)
    assert Workspace.open(tmp_path / "ws").source == images
    other = tmp_path / "other"
    other.mkdir()
    with pytest.raises(WorkspaceError, match="was made for"):
        Workspace.create(tmp_path / "ws", other)
    with pytest.raises(WorkspaceError, match="inside the input folder"):
        Workspace.create(images, images)
    with pytest.raises(WorkspaceError, match="inside the input folder"):
        Workspace.create(images / "ws", images)
    with pytest.raises(WorkspaceError, match="not a cmapsfm workspace"):
        Workspace.open(tmp_path / "nowhere")
    assert ws.enhanced_path("a/b.jpg") == ws.root / "enhanced" / "a" / "b.jpg"


def test_saved_options_keep_other_stages(tmp_path):
    (tmp_path / "images").mkdir()
    ws = Workspace.create(tmp_path / "ws", tmp_path / "images")
    ws.save_options("enhance", EnhanceOptions(clahe_tiles=6))
    ws.save_options("colormap", resolve("colormap", environ={}))
    saved = tomllib.loads(ws.options_path.read_text())
    assert saved["enhance"]["clahe_tiles"] == 6 and saved["colormap"]["source"] == "enhanced"


def test_ledger_ignores_a_torn_last_line(tmp_path):
    (tmp_path / "images").mkdir()
    ledger = Workspace.create(tmp_path / "ws", tmp_path / "images").ledger("x")
    ledger.append([{"key": "a", "v": 1}, {"key": "b", "v": 2}, {"key": "a", "v": 3}])
    with open(ledger.path, "a") as f:
        f.write('{"key": "c", "v"')  # killed mid-write
    assert ledger.load() == {"a": {"key": "a", "v": 3}, "b": {"key": "b", "v": 2}}


def test_a_misplaced_config_key_names_the_file_and_the_table_it_belongs_in(tmp_path):
    cfg = tmp_path / "survey.toml"
    cfg.write_text("[reconstruct]\nmin_features = 500\n")
    with pytest.raises(OptionsError) as err:
        load_config(cfg)
    assert str(err.value) == (f"{cfg}: unknown option 'min_features' in config [reconstruct]; "
                              "it belongs in [features]")


def test_the_report_has_one_writer_and_each_stage_its_part(tmp_path):
    source = tmp_path / "images"
    source.mkdir()
    paths = Workspace.create(tmp_path / "ws", source).models()
    rendered = []

    def markdown(report: dict) -> str:
        rendered.append(report)
        return f"{sorted(report)}\n"

    paths.save_report("reconstruct", {"variant": "bone", "points3D": 10, "dense": {"x": 1}},
                      markdown)
    assert paths.load_report() == {"variant": "bone", "points3D": 10}  # not its key: ignored
    paths.save_report("dense", {"dense": {"points": 5}, "dense_points": 5, "variant": "x"},
                      markdown)
    paths.save_report("selection", {"selection": {"winner": "bone"}}, markdown)
    report = paths.load_report()
    assert report["variant"] == "bone" and report["selection"] == {"winner": "bone"}
    assert "dense" not in report  # made from the model the selection's part came with
    paths.save_report("dense", {"dense": {"points": 5}, "dense_points": 5}, markdown)
    paths.save_report("checked", {"checked": "kept bone"}, markdown)
    assert set(paths.load_report()) == {"variant", "points3D", "checked"}
    paths.save_report("dense", {"dense": {"points": 7}, "dense_points": 7}, markdown)
    paths.save_report("reconstruct", {"variant": "original", "points3D": 12}, markdown)
    assert paths.load_report() == {"variant": "original", "points3D": 12}  # a new model
    assert paths.report_md.read_text() == f"{sorted(rendered[-1])}\n"
    assert json.loads(paths.report_json.read_text()) == rendered[-1]
    with pytest.raises(ValueError, match="unknown report part"):
        paths.save_report("mesh", {}, markdown)
