import json

import numpy as np
import pytest

from dkmp.cli.main import COMMAND_MODULES, build_parser, chosen_command, main
from dkmp.data import write_dataset
from dkmp.data.synthetic import toy_dataset


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    data = root / "toy.h5"
    write_dataset(data, toy_dataset("phantom", 30, seed=0))
    assert (
        main(
            [
                "train",
                "--data",
                str(data),
                "--out",
                str(root / "model"),
                "--epochs",
                "30",
                "--quiet",
                "--threads",
                "1",
            ]
        )
        == 0
    )
    return root, data


def test_train_evaluate_predict(trained, capsys):
    root, data = trained
    assert (root / "model" / "training_curve.png").is_file()
    capsys.readouterr()
    assert (
        main(
            [
                "evaluate",
                "--model",
                str(root / "model"),
                "--data",
                str(data),
                "--out-json",
                str(root / "m.json"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "| phantom |" in out and "DKMP" in out
    metrics = json.loads((root / "m.json").read_text())
    assert metrics["n"] == 3 and np.isfinite(metrics["endpoint_mm"])
    assert (root / "m.png").is_file()
    scene = toy_dataset("phantom", 30, seed=0).subset("test")[0].landmarks
    names = ("start", "left", "right", "next", "grasp")
    lm = {n: p.tolist() for n, p in zip(names, scene)}
    (root / "lm.json").write_text(json.dumps(lm))
    predict = ["predict", "--model", str(root / "model"), "--landmarks", str(root / "lm.json")]
    assert main([*predict, "--n-steps", "10"]) == 0
    pred = json.loads(capsys.readouterr().out)
    assert len(pred["trajectory"]) == 10
    np.testing.assert_allclose(pred["trajectory"][0], lm["grasp"], atol=1e-3)
    assert pred["in_distribution"]["in_distribution"] is True
    assert pred["in_distribution"]["score"] <= pred["in_distribution"]["threshold"]
    assert "average training scene" in pred["attribution"]["sentence"]
    assert pred["endpoint_region_radius"] > 0
    # A radius is read with its level and its calibration.
    assert pred["endpoint_region_coverage"] == 0.9
    assert pred["endpoint_region_method"].startswith("split-conformal on the validation split")


def test_predict_refuses_a_scene_outside_the_envelope(trained, capsys):
    root, _ = trained
    scene = toy_dataset("phantom", 30, seed=0).subset("test")[0].landmarks.copy()
    scene[4, 2] -= 0.2  # the grasp 20 cm below the scene
    names = ("start", "left", "right", "next", "grasp")
    (root / "far.json").write_text(json.dumps({n: p.tolist() for n, p in zip(names, scene)}))
    predict = ["predict", "--model", str(root / "model"), "--landmarks", str(root / "far.json")]
    capsys.readouterr()
    assert main(predict) == 3
    captured = capsys.readouterr()
    refused = json.loads(captured.out)
    assert refused["refused"] is True and "trajectory" not in refused
    assert refused["in_distribution"]["score"] > refused["in_distribution"]["threshold"]
    lines = captured.err.strip().splitlines()
    assert (
        len(lines) == 1
        and "outside the training envelope" in lines[0]
        and "--allow-ood" in lines[0]
    )
    assert main([*predict, "--allow-ood"]) == 0
    captured = capsys.readouterr()
    anyway = json.loads(captured.out)
    assert anyway["in_distribution"]["in_distribution"] is False and len(anyway["trajectory"]) > 2
    assert "output anyway" in captured.err


def test_errors_are_one_line_and_nothing_is_overwritten(trained, capsys):
    root, data = trained
    before = (root / "model" / "model.json").read_text()
    assert main(["train", "--data", str(data), "--out", str(root / "model"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "already exists" in err and "--force" in err and err.count("\n") == 1
    assert (root / "model" / "model.json").read_text() == before

    assert main(["train", "--data", str(root / "nope.h5"), "--out", str(root / "x")]) == 1
    err = capsys.readouterr().err
    assert "--data" in err and "nope.h5: no such file" in err

    (root / "bad.json").write_text(json.dumps({"start": [0, 0, 0]}))
    assert (
        main(["predict", "--model", str(root / "model"), "--landmarks", str(root / "bad.json")])
        == 1
    )
    err = capsys.readouterr().err
    assert "missing ['left', 'right', 'next', 'grasp']" in err

    assert main(["evaluate", "--model", str(root / "none"), "--data", str(data)]) == 1
    assert "no such directory" in capsys.readouterr().err


def test_argument_errors_are_one_line(trained, capsys):
    root, data = trained
    with pytest.raises(SystemExit) as exc:
        main(["train", "--data", str(data), "--out", str(root / "x"), "--epochs", "0"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--epochs" in err and "expected a number from 1 to" in err
    assert main(["predict", "--model", str(root / "model"), "--landmarks", str(root)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(root) in err


def test_help_for_every_command(capsys):
    for cmd in ("train", "evaluate", "predict", "demo", "reproduce", "simulate"):
        with pytest.raises(SystemExit) as exc:
            main([cmd, "--help"])
        assert exc.value.code == 0
        assert "usage: dkmp" in capsys.readouterr().out


def test_a_single_commands_parser_is_the_one_of_the_full_parser():
    full = build_parser()
    for name, parser in full.commands.items():
        one = build_parser(name)
        assert one.commands[name].format_help() == parser.format_help(), name
        assert one.commands[name].format_usage() == parser.format_usage(), name
    others = {c for _, commands in COMMAND_MODULES for c in commands}
    assert others <= set(full.commands)  # the table names what the modules register
    assert set(build_parser("predict").commands) == {"predict"}
    assert set(build_parser("teleop").commands) == {"trial", "teleop"}  # one module
    assert build_parser("no-such-command").commands.keys() == full.commands.keys()


@pytest.mark.parametrize(
    ("argv", "command"),
    [
        (["predict", "--model", "m"], "predict"),
        (["--debug", "trial", "--help"], "trial"),
        (["--deb", "split", "x.h5"], "split"),
        (["--help", "predict"], None),
        (["-h"], None),
        (["--d"], None),
        (["--debug=1", "predict"], None),
        (["--", "predict"], None),
        ([], None),
    ],
)
def test_the_command_is_known_before_parsing_only_when_it_is_sure(argv, command):
    assert chosen_command(argv) == command


def test_top_level_help_and_errors_list_every_command(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    listed = capsys.readouterr().out
    for name in build_parser().commands:
        assert f"    {name} " in listed or f"    {name}\n" in listed
    with pytest.raises(SystemExit) as exc:
        main(["--debug", "predcit"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'predcit'" in err and "'gui'" in err and "'predict'" in err


def test_demo_small(tmp_path, capsys):
    out = tmp_path / "demo"
    assert (
        main(
            [
                "demo",
                "--out",
                str(out),
                "--demos",
                "18",
                "--epochs",
                "5",
                "--quiet",
                "--threads",
                "1",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert text.count("| DKMP |") == 2
    assert (out / "table.md").is_file() and (out / "fig4-phantom.png").is_file()
    assert main(["demo", "--out", str(out), "--demos", "18"]) == 1
