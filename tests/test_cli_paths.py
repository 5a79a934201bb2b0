"""Bad output paths and seeds on the command line: exit 2 naming the option, the value and what is
valid (argparse's own error line), an unwritable place exit 1 with one line, never a traceback;
a scenario file with a byte-order mark reads as without one."""

from __future__ import annotations

import dataclasses
import os
import shutil
from pathlib import Path

import pytest

from orchestrator.cli import main
from orchestrator.common import SEED_MAX, output_dir
from orchestrator.runtime.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "scenarios" / "examples" / "quick_formation.toml"


def _exit(argv: list[str], capsys) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's error: exit 2
        code = exc.code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


@pytest.mark.parametrize(
    "verb",
    [
        ["run", str(QUICK)],
        ["report", str(QUICK.parent)],
        ["experiment", "sweep", str(QUICK), "--set", "network.loss=0"],
        ["experiment", "montecarlo", str(QUICK), "--runs", "2"],
    ],
    ids=lambda v: " ".join(v[:2]),
)
def test_an_output_directory_that_is_a_file_is_refused_before_anything_runs(tmp_path, capsys, verb):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for out, said in ((blocker, f"{blocker}: is a file"), (blocker / "sub", f"{blocker} is a file")):
        code, err = _exit([*verb, "--out", str(out)], capsys)
        assert code == 2 and "argument --out" in err and said in err and "valid:" in err, err
    assert blocker.read_text() == "x"


def test_a_place_the_run_cannot_create_is_one_line_of_refused_input(tmp_path, capsys):
    """/proc takes no new directory (whatever the user, root too): exit 2 before anything runs,
    one line naming the path, why and what is valid (not exit 1 with a bare errno)."""
    target = Path("/proc/auv-cosim-test/run")
    code, err = _exit(
        ["run", str(QUICK), "--agents", "inprocess", "--no-progress", "--out", str(target)], capsys
    )
    assert code == 2, err
    (line,) = err.strip().splitlines()
    assert (
        line.startswith("--out /proc/auv-cosim-test/run: cannot make the run directory: ")
        and "valid:" in line
    )


@pytest.mark.parametrize("seed", ["-1", str(SEED_MAX + 1), "1.5", "x"])
def test_run_refuses_a_seed_the_scenario_could_not_hold(tmp_path, capsys, seed):
    code, err = _exit(["run", str(QUICK), "--seed", seed, "--out", str(tmp_path / "r")], capsys)
    assert code == 2 and "argument --seed" in err and f"0 to {SEED_MAX}" in err, err
    assert not (tmp_path / "r").exists()


def test_scenario_new_names_a_missing_directory_and_a_directory_given_as_the_file(tmp_path, capsys):
    code, err = _exit(
        ["scenario", "new", str(tmp_path / "nodir" / "x.toml"), "--vehicles", "3", "--formation", "v"], capsys
    )
    assert code == 2 and "its directory" in err and "does not exist" in err, err
    code, err = _exit(
        ["scenario", "new", str(tmp_path), "--vehicles", "3", "--formation", "v", "--force"], capsys
    )
    assert code == 2 and "is a directory" in err, err
    code, _ = _exit(
        ["scenario", "new", str(tmp_path / "ok.toml"), "--vehicles", "3", "--formation", "v"], capsys
    )
    assert code == 0 and (tmp_path / "ok.toml").is_file()


def test_a_byte_order_mark_is_not_part_of_the_scenario(tmp_path):
    shutil.copy(QUICK, tmp_path / "plain.toml")
    (tmp_path / "bom.toml").write_bytes(b"\xef\xbb\xbf" + QUICK.read_bytes())
    assert (
        load_scenario(tmp_path / "bom.toml").resolved_toml().split("\n", 2)[2]
        == load_scenario(tmp_path / "plain.toml").resolved_toml().split("\n", 2)[2]
    )


def test_run_says_a_randomize_table_is_not_used_by_it(tmp_path, capsys):
    text = QUICK.read_text().split("[[events]]")[0].replace("stop_time = 20.0", "stop_time = 1.0", 1)
    plain = tmp_path / "plain.toml"
    plain.write_text(text + "\n# a [randomize] table in a comment is no table\n")
    drawn = tmp_path / "drawn.toml"
    drawn.write_text(text + "\n[randomize]\ninitial_state = { x = 1.0 }\n")
    said = "the [randomize] table is for `auv-cosim experiment montecarlo`"
    for path, warned in ((plain, False), (drawn, True)):
        argv = [
            "run",
            str(path),
            "--agents",
            "inprocess",
            "--no-progress",
            "--out",
            str(tmp_path / path.stem),
        ]
        code, err = _exit(argv, capsys)
        assert code == 0, err
        assert (said in err) is warned, err


def test_a_run_whose_plant_does_not_open_claims_nothing_about_sessions(tmp_path, capsys):
    """The plants open before any agent session: a run stopped there has no integrity to report
    (it said 'NOT authenticated (--insecure)' without --insecure)."""
    import zipfile

    import tomli_w

    from fmus.build import builtin_map, ensure_built

    bad = tmp_path / "clash.fmu"
    bad.write_bytes(ensure_built("auv5dof-fmi2").read_bytes())
    with zipfile.ZipFile(bad, "a") as z:  # a member under a path another member made a file
        z.writestr("resources/up", b"a file")
        z.writestr("resources/up/x.txt", b"under it")
    import tomllib

    doc = tomllib.loads(QUICK.read_text())
    doc["vehicles"][1].update(plant=str(bad), map=str(builtin_map("auv5dof-fmi2")))
    src = tmp_path / "s.toml"
    src.write_text(tomli_w.dumps(doc))
    out = tmp_path / "run"
    code = main(["run", str(src), "--agents", "processes", "--no-progress", "--out", str(out)])
    said = capsys.readouterr()
    text = said.out + said.err
    summary = __import__("json").loads((out / "summary.json").read_text())
    assert code != 0 and "clash.fmu" in summary["stopped_reason"], text
    assert "integrity" not in summary and "NOT authenticated" not in text and "integrity:" not in text


def test_an_output_directory_others_may_write_in_is_refused_unless_sticky(tmp_path, capsys):
    """In a directory every user may write in, another user could plant links named as the run's
    files (timeseries.csv -> a file of yours); the sticky bit (as /tmp has) keeps them out."""
    import os

    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)
    code, err = _exit(["run", str(QUICK), "--out", str(shared)], capsys)
    assert code == 2 and "is a directory other users may write in (mode 0777" in err, err
    assert err.count("valid:") == 1 and list(shared.iterdir()) == []
    os.chmod(shared, 0o1777)
    assert output_dir(str(shared)) == shared
    own = tmp_path / "own"
    own.mkdir(mode=0o755)
    assert output_dir(str(own)) == own and output_dir(str(own / "new")) == own / "new"


@pytest.mark.skipif(getattr(os, "getuid", lambda: 1)() != 0, reason="chown to another user needs root")
def test_a_run_directory_another_user_owns_is_refused_even_by_default(tmp_path, capsys, monkeypatch):
    """Its owner may write in it whatever its mode (0755 here): a link they planted, named as a
    run file, would make the run overwrite one of this user's files. Refused as --out, as the
    default runs/<stem>, and by run_scenario itself; nothing is written through the link."""
    from orchestrator.runtime.master import run_scenario

    victim = tmp_path / "victim.txt"
    victim.write_text("mine")
    monkeypatch.chdir(tmp_path)
    theirs = tmp_path / "runs" / QUICK.stem
    theirs.mkdir(parents=True, mode=0o755)
    (theirs / "scenario.toml").symlink_to(victim)
    os.chown(theirs, 12345, 12345)
    for argv in (["run", str(QUICK), "--out", str(theirs)], ["run", str(QUICK)]):
        code, err = _exit(argv, capsys)
        assert code == 2 and "is a directory another user owns (uid 12345" in err, err
    with pytest.raises(ValueError, match="another user owns"):
        run_scenario(load_scenario(QUICK), out_dir=theirs)
    assert victim.read_text() == "mine"


def test_a_reused_run_directory_keeps_nothing_of_the_previous_run(tmp_path):
    """A previous run's .mat, recording and agent logs are removed when a run starts in its
    directory (a csv-only, in-process run writes none of them, and would leave them for its own);
    a file that is not the run's stays, and a link is removed, not what it points to."""
    from orchestrator.runtime.master import run_scenario

    out = tmp_path / "run"
    (out / "agents").mkdir(parents=True)
    for name in ("timeseries.mat", "run.mcap", "agents/agent-L.log", "agents/agent-F1.log", "notes.txt"):
        (out / name).write_text("old")
    kept = tmp_path / "kept.txt"
    kept.write_text("mine")
    (out / "agents" / "agent-F2.log").symlink_to(kept)
    sc = load_scenario(QUICK)
    run_scenario(
        dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, stop_time=0.1)), out_dir=out
    )
    left = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    assert left == ["agents", "messages.csv", "notes.txt", "scenario.toml", "summary.json", "timeseries.csv"]
    assert kept.read_text() == "mine"
