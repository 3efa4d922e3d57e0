"""A command's outputs as one set (core/files/output_set.py): staged, put in place whole, the
previous complete set kept, an interrupted set beside a complete one, one writer at a time."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from momo_prt.core.files.output_set import (OutputSet, OutputSetError, check_fit_model, is_complete,
                                            model_fingerprint, read_manifest, recover)


def _write(s, **files):
    for name, text in files.items():
        with open(s.path(name), "w") as f:
            f.write(text)


def test_a_set_is_staged_then_put_in_place_with_its_manifest(tmp_path):
    out = tmp_path / "F"
    with OutputSet(out, "fit", {"iterations": 10}) as s:
        _write(s, **{"trace.csv": "a", "report.html": "{}"})
        assert not out.exists() and os.path.isdir(s.folder) and (tmp_path / "F.lock").exists()
        where, note = s.commit()
    assert where == str(out) and note is None and not (tmp_path / "F.lock").exists()
    m = read_manifest(out)
    assert m["complete"] and not m["interrupted"] and set(m["files"]) == {"trace.csv", "report.html"}
    assert m["files"]["trace.csv"]["bytes"] == 1 and len(m["files"]["trace.csv"]["sha256"]) == 64
    assert is_complete(out) and sorted(os.listdir(tmp_path)) == ["F"]


def test_a_new_set_replaces_the_old_whole_and_keeps_it_as_previous(tmp_path):
    out = tmp_path / "F"
    with OutputSet(out, "fit") as s:
        _write(s, **{"trace.csv": "old", "report.md": "x", "metrics.csv": "x"})
        s.commit()
    with OutputSet(out, "fit") as s:
        _write(s, **{"trace.csv": "new"})
        where, note = s.commit()
    assert sorted(os.listdir(out)) == ["manifest.json", "trace.csv"]          # no stale report.md
    assert (out / "trace.csv").read_text() == "new" and "previous" in note
    assert (tmp_path / "F.previous" / "report.md").exists()


def test_an_interrupted_set_never_replaces_a_complete_one(tmp_path):
    out = tmp_path / "F"
    with OutputSet(out, "fit") as s:
        _write(s, **{"trace.csv": "complete"})
        s.commit()
    with OutputSet(out, "fit") as s:
        _write(s, **{"trace.csv": "interrupted"})
        where, note = s.commit(interrupted=True)
    assert where == str(tmp_path / "F.interrupted") and "kept" in note
    assert (out / "trace.csv").read_text() == "complete" and read_manifest(where)["interrupted"]
    # over an interrupted (or no) set an interrupted one does take the place
    with OutputSet(tmp_path / "G", "fit") as s:
        _write(s, **{"trace.csv": "i"})
        assert s.commit(interrupted=True)[0] == str(tmp_path / "G")


def test_leaving_without_a_commit_leaves_the_old_set_and_no_staging(tmp_path):
    out = tmp_path / "F"
    with OutputSet(out, "fit") as s:
        _write(s, **{"trace.csv": "old"})
        s.commit()
    with pytest.raises(RuntimeError):
        with OutputSet(out, "fit") as s:
            _write(s, **{"trace.csv": "half"})
            raise RuntimeError("the command failed")
    assert sorted(os.listdir(tmp_path)) == ["F"] and (out / "trace.csv").read_text() == "old"


def test_one_writer_at_a_time_and_a_dead_writers_leftovers_are_recovered(tmp_path):
    out = tmp_path / "F"
    with OutputSet(out, "fit"):
        with pytest.raises(OutputSetError, match=r"F: another run \(pid \d+\) is writing this output"):
            OutputSet(out, "fit").__enter__()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    (tmp_path / "F.lock").write_text(dead + "\n")
    stale = tmp_path / f".F.staging-{dead}"
    stale.mkdir()
    (stale / "trace.csv").write_text("half")
    with OutputSet(out, "fit") as s:                      # the dead writer's lock and staging are gone
        assert not stale.exists()
        s.commit()
    assert sorted(os.listdir(tmp_path)) == ["F"]


def test_a_kill_between_the_two_renames_is_finished_on_the_next_start(tmp_path):
    out = tmp_path / "F"
    with OutputSet(out, "fit") as s:
        _write(s, **{"trace.csv": "old"})
        s.commit()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    staging = tmp_path / f".F.staging-{dead}"
    staging.mkdir()
    (staging / "trace.csv").write_text("new")
    (staging / "manifest.json").write_text(json.dumps({"complete": True, "files": {"trace.csv": {"bytes": 3}}}))
    os.replace(out, tmp_path / "F.previous")              # the kill came here
    recover(out)
    assert (out / "trace.csv").read_text() == "new" and is_complete(out)


def test_an_unwritable_folder_fails_at_the_start(tmp_path):
    if os.geteuid() == 0:
        blocker = tmp_path / "file"
        blocker.write_text("not a folder")
        with pytest.raises(OutputSetError, match="cannot write the output here"):
            OutputSet(blocker / "F", "fit").__enter__()
    else:
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        with pytest.raises(OutputSetError, match="cannot write the output here"):
            OutputSet(ro / "F", "fit").__enter__()
    (tmp_path / "plain").write_text("x")
    with pytest.raises(OutputSetError, match="plain: exists and is not a folder"):
        OutputSet(tmp_path / "plain", "fit").__enter__()


def test_a_symlinked_out_stays_a_symlink(tmp_path):
    (tmp_path / "real").mkdir()
    os.symlink(tmp_path / "real", tmp_path / "link")
    with OutputSet(tmp_path / "link", "fit") as s:
        _write(s, **{"trace.csv": "a"})
        s.commit()
    assert os.path.islink(tmp_path / "link") and (tmp_path / "link" / "trace.csv").read_text() == "a"


def test_a_fit_of_another_model_of_the_same_ranks_is_refused(fake_ao, tmp_path):
    from momo_prt.core.synthetic import synthesize
    a = synthesize("low", 0, fake_ao).face.truncate(5, 5, 0)
    b = synthesize("low", 1, fake_ao).face.truncate(5, 5, 0)          # same ranks, other modes
    assert model_fingerprint(a) != model_fingerprint(b)
    from momo_prt.core.files.params_io import write_rps
    from momo_prt.core.render.params import RenderParameter
    with OutputSet(tmp_path / "F", "fit", model=a, inputs={"model": "a.h5"}) as s:
        write_rps(s.path("fit.rps"), RenderParameter.default_square())
        s.commit()
    check_fit_model(tmp_path / "F" / "fit.rps", a)
    with pytest.raises(OutputSetError, match=r"F/fit.rps: this fit is of a.h5, not of b.h5"):
        check_fit_model(tmp_path / "F" / "fit.rps", b, "b.h5")
    check_fit_model(tmp_path / "elsewhere.rps", b)         # no manifest (a reference .rps): nothing to check


def test_a_folder_of_other_files_is_refused_and_an_old_fit_folder_is_replaced(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    (home / "thesis.tex").write_text("precious")
    with pytest.raises(OutputSetError, match="home: holds files this command did not write"):
        OutputSet(home, "fit").__enter__()
    assert (home / "thesis.tex").read_text() == "precious" and sorted(os.listdir(tmp_path)) == ["home"]
    old = tmp_path / "old_fit"                  # written before manifests: only the fit's own files
    old.mkdir()
    (old / "trace.csv").write_text("old")
    (old / "report.html").write_text("{}")
    with OutputSet(old, "fit") as s:
        _write(s, **{"trace.csv": "new"})
        s.commit()
    assert (old / "trace.csv").read_text() == "new" and (tmp_path / "old_fit.previous" / "report.html").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    with OutputSet(empty, "fit") as s:
        _write(s, **{"trace.csv": "x"})
        assert s.commit() == (str(empty), None)



def _dead_pid():
    return subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()


def test_a_resumable_set_keeps_its_work_when_stopped_and_starts_from_the_complete_sets_targets(tmp_path):
    out = tmp_path / "Q"
    with OutputSet(out, "experiment quantitative", resumable=True) as s:
        os.makedirs(s.path("targets"))
        _write(s, **{"targets/target_000.json": "[0]", "report.md": "r1"})
        s.commit()
    with pytest.raises(KeyboardInterrupt):
        with OutputSet(out, "experiment quantitative", resumable=True) as s:
            assert s.resumes and sorted(os.listdir(s.folder)) == ["targets"]      # the targets, not the report
            _write(s, **{"targets/target_001.json": "[1]"})
            raise KeyboardInterrupt
    assert "resumes from it" in s.left_note() and (out / "report.md").read_text() == "r1" and is_complete(out)
    (tmp_path / "Q.lock").write_text(_dead_pid() + "\n")                         # and then it was killed
    with OutputSet(out, "experiment quantitative", resumable=True) as s:
        assert sorted(os.listdir(s.path("targets"))) == ["target_000.json", "target_001.json"]
        _write(s, **{"report.md": "r2"})
        where, note = s.commit()
    assert (out / "report.md").read_text() == "r2" and "Q.previous" in note
    assert set(read_manifest(out)["files"]) == {"report.md", "targets/target_000.json", "targets/target_001.json"}
    assert sorted(os.listdir(tmp_path)) == ["Q", "Q.previous"]
    with OutputSet(tmp_path / "R", "experiment quantitative", resumable=True) as s:
        assert not s.resumes                                                   # nothing to start from


def test_one_output_file_one_writer_and_a_killed_writers_temporary_files_removed(tmp_path):
    from momo_prt.core.files.atomic import atomic_write_text
    from momo_prt.core.files.output_set import OutputFile
    out = tmp_path / "tm.h5"
    with OutputFile(out):
        with pytest.raises(OutputSetError, match=r"tm.h5: another run \(pid \d+\) is writing this output"):
            OutputFile(out).__enter__()
        atomic_write_text(out, "model")
    assert sorted(os.listdir(tmp_path)) == ["tm.h5"]
    dead = _dead_pid()
    (tmp_path / "tm.h5.lock").write_text(dead + "\n")
    (tmp_path / f".tm.h5.{dead}.x1y2.tmp").write_text("half a model")             # SIGKILL mid-write
    (tmp_path / f".tm.h5.{os.getpid()}.x1y2.tmp").write_text("a live writer's")
    (tmp_path / f".other.h5.{dead}.x1y2.tmp").write_text("not this output's")
    with OutputFile(out):
        assert sorted(os.listdir(tmp_path)) == [f".other.h5.{dead}.x1y2.tmp", f".tm.h5.{os.getpid()}.x1y2.tmp",
                                                "tm.h5", "tm.h5.lock"]
    with pytest.raises(OutputSetError, match="is a folder"):
        OutputFile(tmp_path).__enter__()


_WRITER = """
import sys, runpy
momo_prt = runpy.run_path(sys.argv[1])["load_package"]()
from momo_prt.core.files.atomic import atomic_write_text
from momo_prt.core.files.output_set import OutputSet
with OutputSet(sys.argv[2], "fit", resumable=sys.argv[3] == "1") as s:
    atomic_write_text(s.path("trace.csv"), sys.argv[4])
    atomic_write_text(s.path("report.html"), sys.argv[4])
    s.commit()
"""


@pytest.mark.parametrize("resumable", [False, True])
def test_a_kill_at_each_rename_leaves_the_old_or_the_new_set_and_the_next_start_finishes_it(tmp_path, resumable):
    """SIGKILL just before each rename of a re-write (the files' atomic writes, the exchange, the
    move of the old set to .previous): --out is always a complete set, the old or the new one, and
    after recover() it is the new one with the old one as .previous, or the old one alone."""
    from pathlib import Path
    repo = Path(__file__).parents[2]
    out = tmp_path / "F"
    script = tmp_path / "writer.py"
    script.write_text(_WRITER)

    def write(text, fault=None):
        env = {**os.environ, **({"MOMO_PRT_FAULT_AT_REPLACE": str(fault)} if fault else {})}
        return subprocess.run([sys.executable, str(script), str(repo / "cli.py"), str(out), "1" if resumable else "0",
                               text], env=env, capture_output=True, text=True).returncode
    k = 0
    while True:
        k += 1
        shutil.rmtree(tmp_path / "F.previous", ignore_errors=True)
        assert write("old") == 0 and (out / "trace.csv").read_text() == "old"
        rc = write("new", fault=k)
        assert is_complete(out) and (out / "trace.csv").read_text() in ("old", "new"), k      # never absent, never mixed
        recover(out)
        now = (out / "trace.csv").read_text()
        assert is_complete(out) and (out / "report.html").read_text() == now
        if now == "new":
            assert (tmp_path / "F.previous" / "trace.csv").read_text() == "old", k
        left = {n for n in os.listdir(tmp_path) if ".staging-" in n or n.endswith(".lock")}
        assert not left, (k, left)
        if rc == 0:
            break
    assert k >= 4                      # two files, then the exchange and the move to .previous


def test_a_set_is_checked_before_it_is_put_in_place_and_space_before_the_work(tmp_path, monkeypatch):
    import shutil as sh
    out = tmp_path / "F"
    with OutputSet(out, "fit") as s:
        _write(s, **{"trace.csv": "old"})
        s.commit()
    for name, text, problem in (("fit.rps", '{"version": "V4.0"}', "fit.rps: the output written is not readable"),
                                ("summary.json", '{"cut', "summary.json: the output written is not readable"),
                                ("fit.png", "\x89PNG\r\n\x1a\n", "fit.png: the output written is not readable")):
        with pytest.raises(OutputSetError, match=problem):
            with OutputSet(out, "fit") as s:
                _write(s, **{name: text})
                s.commit()
        assert sorted(os.listdir(out)) == ["manifest.json", "trace.csv"] and sorted(os.listdir(tmp_path)) == ["F"]
    usage = sh.disk_usage(tmp_path)
    monkeypatch.setattr(sh, "disk_usage", lambda p: usage._replace(free=5_000_000))
    with pytest.raises(OutputSetError, match=r": 5.0 MB free, this run writes about 12.0 MB"):
        OutputSet(tmp_path / "G", "fit", need_bytes=12_000_000).__enter__()
    assert sorted(os.listdir(tmp_path)) == ["F"]                  # no lock left behind


@pytest.mark.parametrize("kind", ["file", "symlink", "user-folder"])
@pytest.mark.parametrize("neighbour", ["previous", "interrupted"])
def test_a_neighbour_that_is_not_ours_is_refused_at_the_start_and_never_removed(tmp_path, kind, neighbour):
    """``<out>.previous`` / ``<out>.interrupted`` as an ordinary file, a symlink or a folder of the
    user's own files: the run is refused before it writes anything, naming the path; the neighbour
    and the earlier set stay as they were."""
    out = tmp_path / "F"
    with OutputSet(out, "fit") as s:
        _write(s, **{"trace.csv": "complete"})
        s.commit()
    path = tmp_path / f"F.{neighbour}"
    if kind == "file":
        path.write_text("mine")
    elif kind == "symlink":
        (tmp_path / "elsewhere").mkdir()
        path.symlink_to(tmp_path / "elsewhere")
    else:
        path.mkdir()
        (path / "thesis.tex").write_text("mine")
    with pytest.raises(OutputSetError, match=rf"F\.{neighbour}: is a"):
        with OutputSet(out, "fit"):
            pass
    assert (out / "trace.csv").read_text() == "complete"
    assert (path / "thesis.tex").read_text() == "mine" if kind == "user-folder" else os.path.lexists(path)
    assert not [p for p in os.listdir(tmp_path) if ".staging-" in p or p.endswith(".lock")]


def test_a_neighbour_changed_during_the_run_stops_the_commit_before_anything_moves(tmp_path):
    """A file put at ``<out>.previous`` while the run writes: the commit refuses before the swap —
    never a failure reported after the new set is in place — and the earlier set stays."""
    out = tmp_path / "F"
    with OutputSet(out, "fit") as s:
        _write(s, **{"trace.csv": "old"})
        s.commit()
    with OutputSet(out, "fit") as s:
        _write(s, **{"trace.csv": "new"})
        (tmp_path / "F.previous").write_text("appeared")
        with pytest.raises(OutputSetError, match=r"F\.previous: is a file"):
            s.commit()
    assert (out / "trace.csv").read_text() == "old" and (tmp_path / "F.previous").read_text() == "appeared"


def test_an_input_inside_a_folder_the_commit_would_replace_is_refused(tmp_path):
    """An input of the run lying in ``<out>.previous`` (which a commit replaces) is refused at the
    start, naming it; an input inside ``<out>`` itself is allowed (the commit keeps it, as .previous)."""
    out = tmp_path / "F"
    for _ in range(2):                                  # F and F.previous, both sets
        with OutputSet(out, "fit") as s:
            _write(s, **{"trace.csv": "t"})
            s.commit()
    (out / "fit.rps").write_text("{}")                  # stand-ins for a fit's files (never read here)
    (tmp_path / "F.previous" / "fit.rps").write_text("{}")
    fit = tmp_path / "F.previous" / "fit.rps"
    with pytest.raises(OutputSetError, match=r"F\.previous/fit\.rps: lies in .*F\.previous, which this run's result"):
        with OutputSet(out, "texture", inputs={"fit": [str(out / "fit.rps"), str(fit)]}):
            pass
    assert fit.exists()
    with OutputSet(out, "texture", inputs={"fit": str(out / "fit.rps")}) as s:
        _write(s, **{"face.obj": "o"})
        s.commit()
    assert (tmp_path / "F.previous" / "fit.rps").read_text() == "{}"      # the input, kept with its set


def test_a_symlink_loop_as_out_is_refused_and_left_as_it_is(tmp_path):
    out = tmp_path / "loop"
    os.symlink(tmp_path / "loop2", out)
    os.symlink(out, tmp_path / "loop2")
    with pytest.raises(OutputSetError, match=r"loop: is a symlink loop"):
        with OutputSet(out, "fit"):
            pass
    assert os.path.islink(out) and os.readlink(out) == str(tmp_path / "loop2")
    assert sorted(os.listdir(tmp_path)) == ["loop", "loop2"]
