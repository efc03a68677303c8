"""CLI input errors: one line on stderr, documented non-zero exit code, no traceback."""

import pytest

from dsnvo.cli import main


def _run(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err
    return code, err


def test_unknown_kitti_sequence_names_the_path_and_suggests_a_preset(capsys, tmp_path):
    code, err = _run(capsys, ["run", "--seq", "00", "--data", str(tmp_path), "--quiet"])
    assert code == 3
    assert err.count("\n") == 1 and "Traceback" not in err
    assert str(tmp_path / "sequences" / "00") in err and "sim00" in err


def test_no_data_root_at_all(capsys, monkeypatch):
    monkeypatch.delenv("DSNVO_DATA", raising=False)
    code, err = _run(capsys, ["run", "--seq", "05", "--quiet"])
    assert code == 3 and "--data" in err and "DSNVO_DATA" in err


def test_unknown_depth_provider(capsys, synth_root):
    root, names = synth_root
    code, err = _run(capsys, ["run", "--seq", names[0], "--data", str(root), "--depth", "magic", "--quiet",
                              "--out", str(root / "out")])
    assert code == 2 and "magic" in err and err.count("\n") == 1


def test_bad_set_key_and_bad_value(capsys):
    code, err = _run(capsys, ["config", "show", "--set", "frontend.max_featurez=3"])
    assert code == 2 and "frontend.max_featurez" in err
    code, err = _run(capsys, ["config", "show", "--set", "frontend.max_features=many"])
    assert code == 2 and "frontend.max_features" in err


def test_config_file_unknown_key_and_wrong_type(capsys, tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[backend]\nwindow = 'ten'\n")
    code, err = _run(capsys, ["config", "show", "--config", str(p)])
    assert code == 2 and "backend.window" in err
    p.write_text("[backend]\nwindoww = 3\n")
    code, err = _run(capsys, ["config", "show", "--config", str(p)])
    assert code == 2 and "backend.windoww" in err


def test_config_show_prints_documented_defaults(capsys):
    assert main(["config", "show"]) == 0
    out = capsys.readouterr().out
    assert "backend.window = 10" in out and "#" in out
    assert "frontend." in out and "depth.provider" in out


def test_bad_frames_range(capsys, synth_root):
    root, names = synth_root
    code, err = _run(capsys, ["run", "--seq", names[0], "--data", str(root), "--frames", "30:10", "--depth", "gt",
                              "--quiet", "--out", str(root / "out")])
    assert code == 2 and "--frames" in err


def test_help_lists_subcommands(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for cmd in ("run", "compare", "demo", "eval", "data", "depth", "train", "config"):
        assert cmd in out


def test_run_with_several_depth_providers_points_to_compare(capsys, synth_root):
    root, names = synth_root
    code, err = _run(capsys, ["run", "--seq", names[0], "--data", str(root), "--depth", "gt,none", "--quiet",
                              "--out", str(root / "out")])
    assert code == 2 and "dsnvo compare" in err and err.count("\n") == 1


def test_depth_specs_keep_their_options():
    from dsnvo.depth.providers import split_depth_specs
    from dsnvo.pipeline import provider_label

    assert split_depth_specs("dsn,scale=height,none, stereo") == ["dsn,scale=height", "none", "stereo"]
    assert split_depth_specs("dsn:/m/x.pt,scale=height,height=1.7") == ["dsn:/m/x.pt,scale=height,height=1.7"]
    assert provider_label("dsn,scale=height") != provider_label("dsn")
