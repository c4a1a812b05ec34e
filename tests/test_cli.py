"""The command line: every command has help; bad input exits 2 with one clear line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from handover.cli import build_parser, main

GOLDEN = Path(__file__).parent / "data" / "golden"
PAIR = GOLDEN / "k4abt_pair.input.mcap"

COMMANDS = [
    "router",
    "run",
    "record",
    "replay",
    "export",
    "monitor",
    "echo",
    "keys",
    "estop",
    "config",
    "up",
    "bench",
    "calibrate",
    "sim",
]


@pytest.mark.parametrize("cmd", COMMANDS)
def test_every_command_has_help(cmd: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0
    assert "usage: handover " + cmd in capsys.readouterr().out


def test_parser_lists_every_command() -> None:
    text = build_parser().format_help()
    for cmd in COMMANDS:
        assert cmd in text


def test_run_with_bad_settings_exits_2_with_a_message(tmp_path) -> None:  # type: ignore[no-untyped-def]
    p = tmp_path / "bad.toml"
    p.write_text(
        'service = "planner"\nname = "planner"\ndeployment = "simulation"\nrate_hz = "fast"\n'
    )
    r = subprocess.run(
        [sys.executable, "-m", "handover", "run", str(p)],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "rate_hz" in r.stderr and "Traceback" not in r.stderr


def test_keys_and_config_print(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["keys"]) == 0
    out = capsys.readouterr().out
    assert "handover/sensors/{sensor_id}/body" in out and "FusedHands" in out
    assert main(["config", "kinect_bottom"]) == 0
    assert 'sensor_id = "bottom"' in capsys.readouterr().out


def test_replay_and_export_of_a_missing_file(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["replay", str(tmp_path / "nope.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["export", "x.mcap", "-o", "y.mcap"]) == 2


def test_export_defaults_to_its_only_encoding(tmp_path: Path) -> None:
    from handover.logs.mcap_io import iter_log

    out = tmp_path / "json.mcap"
    assert main(["export", str(GOLDEN / "exp1.input.mcap"), "-o", str(out)]) == 0
    first = next(iter(iter_log(out)))
    assert first.data.lstrip().startswith(b"{")  # JSON, as --json writes it


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    from importlib.metadata import version

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"handover {version('handover')}"


def test_bench_table1_rejects_unknown_method(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["bench", "table1", "--methods", "psychic", "--reps", "1", "--quiet"]) == 2
    assert "valid" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["bench", "controller", "--seconds", "5"], "bench controller takes no --seconds"),
        (["bench", "table1", "--rate", "30"], "bench table1 takes no --rate"),
        (["bench", "codec", "-n", "10"], "bench codec takes no -n"),
        (["bench", "codec", "--zenoh-mode", "peer"], "bench codec takes no --zenoh-mode"),
        (["bench", "codec", "--seconds", "0"], "--seconds must be > 0"),
    ],
)
def test_bench_refuses_an_option_it_would_ignore(
    argv: list[str], says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert says in err
    if "takes no" in says:
        assert "it is for:" in err  # which benches do take it


def _cli_cases(tmp: Path) -> list[list[str]]:
    (tmp / "not.mcap").write_text("hello, I am not an MCAP file\n")
    (tmp / "bad.toml").write_text(
        'service = "fusion"\nname = "fusion"\ndeployment = "simulation"\n'
        '[fusion]\nmethod = "psychic"\n'
    )
    (tmp / "nodeploy.toml").write_text('service = "fusion"\nname = "fusion"\n')
    (tmp / "magic.mcap").write_bytes(b"\x89MCAP0\r\n")
    (tmp / "contradiction.toml").write_text(
        'name = "c"\ndescription = "d"\nmethods = ["weighted"]\nexperiments = [1]\nreps = 1\n'
        '[[cells]]\n"settings.planner.l_h_m" = 0.5\n'
    )
    (tmp / "real_fusion.toml").write_text(
        'service = "fusion"\nname = "fusion"\ndeployment = "real"\ncalibration = "file"\n'
        f'calibration_file = "{tmp / "none.json"}"\n'
    )
    return [
        ["replay", str(tmp / "missing.mcap")],
        ["replay", str(tmp / "not.mcap")],
        ["export", str(tmp / "not.mcap"), "-o", str(tmp / "y.mcap")],
        ["run", str(tmp / "bad.toml")],
        ["run", str(tmp / "nodeploy.toml")],
        ["run", str(tmp / "real_fusion.toml")],
        ["run", "no_such_instance"],
        ["run", "fusion", "--log-level", "LOUD"],
        ["up", "--method", "psychic"],
        ["up", "--scenario", str(tmp / "nowhere.toml")],
        ["monitor", "--once", "1", "-e", "tcp/127.0.0.1:9"],
        # outputs that cannot be written are refused before the work (they were tracebacks)
        ["export", str(GOLDEN / "exp1.input.mcap"), "-o", str(tmp / "nodir" / "x.mcap")],
        ["export", str(GOLDEN / "exp1.input.mcap"), "-o", str(tmp)],
        ["calibrate", "sensors", str(PAIR), "-o", str(tmp / "nodir" / "c.json")],
        ["rerun", str(GOLDEN / "exp1.input.mcap"), "-o", str(tmp / "r.mcap")],  # no box
        ["bench", "sweep", str(tmp / "contradiction.toml")],
        ["export", str(tmp / "magic.mcap"), "-o", str(tmp / "m.mcap")],  # no message at all
        ["monitor", "--once", "1", "-e", "notanendpoint"],  # which flag and why, not "1 error"
    ]


@pytest.mark.parametrize("case", range(18))
def test_a_user_error_is_one_line_and_exit_2(case: int, tmp_path: Path) -> None:
    argv = _cli_cases(tmp_path)[case]
    r = subprocess.run(
        [sys.executable, "-m", "handover", *argv],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert r.returncode == 2, (argv, r.stderr)
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    # argparse's own refusals print the usage first; ours are exactly one line
    assert len(lines) == 1 or lines[0].startswith("usage:"), lines
