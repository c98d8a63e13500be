"""Issue 6, scale-out: the same sweep on Dask distributed (a small local cluster) and
serially gives identical numbers; an interrupted sweep resumes from its last completed
chunk and ends with the same numbers as an uninterrupted one."""

import h5py
import numpy as np
import pytest

from pipeline import cli
from pipeline import montecarlo as mcstage

from conftest import SCENARIOS

T3 = str(SCENARIOS / "paper_table3.toml")
ARGS = ["--trials", "1200", "--seed", "5", "--sweep", "errors.crossing_time_s=1e-4,1e-3",
        "--set", "montecarlo.chunk_trials=400", "--method", "paper,gls", "--quiet"]


def thetas(path):
    with h5py.File(path) as f:
        return {m: f[f"methods/{m}/theta"][()] for m in f["methods"] if m.isalpha()
                and isinstance(f[f"methods/{m}"], h5py.Group)}


def run(capsys, *argv):
    rc = cli.main(list(map(str, argv)))
    out, err = capsys.readouterr()
    return rc, out, err


def test_dask_local_cluster_identical_to_serial(tmp_path, capsys):
    pytest.importorskip("dask.distributed")
    a, b = tmp_path / "serial.h5", tmp_path / "dask.h5"
    rc, _, err = run(capsys, "montecarlo", T3, *ARGS, "--workers", "1", "-o", a)
    assert rc == 0, err
    rc, _, err = run(capsys, "montecarlo", T3, *ARGS, "--backend", "dask", "--workers", "2",
                     "-o", b)
    assert rc == 0, err
    ta, tb = thetas(a), thetas(b)
    assert set(ta) == {"paper", "gls"} == set(tb)
    for m in ta:
        assert ta[m].shape == (2, 1200, 9)
        np.testing.assert_array_equal(ta[m], tb[m])


def test_dask_run_prints_no_dask_log(tmp_path):
    """`fsr montecarlo --backend dask` as a command: stderr holds the progress and nothing
    of Dask's own (about 30 INFO lines of its scheduler, which runs in the command's
    process, and a CommClosedError traceback as the workers closed, before session 15)."""
    import os
    import subprocess
    import sys

    pytest.importorskip("dask.distributed")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.run([sys.executable, "-m", "pipeline.cli", "montecarlo", T3, "--trials",
                        "200", "--backend", "dask", "--workers", "2", "-o",
                        str(tmp_path / "d.h5")], capture_output=True, text=True,
                       timeout=300, env=dict(os.environ, PYTHONPATH=root), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "distributed" not in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_dask_task_failure_is_raised_with_the_logs_silenced():
    """The local cluster's workers log at CRITICAL only (a heartbeat's ERROR and traceback
    as the cluster closed had reached stderr after a successful run on a loaded machine,
    session 18): a task's own failure still reaches the caller, raised through its future,
    and the failed task delivers no result (the others' results, if delivered, are
    right)."""
    import math

    pytest.importorskip("dask.distributed")
    from pipeline import executor

    got = {}
    with pytest.raises(ValueError, match="math domain error"):
        executor._run_dask(math.sqrt, [(0, 4.0), (1, -1.0), (2, 9.0)], 2, None,
                           lambda k, r: got.__setitem__(k, r))
    assert 1 not in got and all(got[k] == math.sqrt(v) for k, v in ((0, 4.0), (2, 9.0))
                                if k in got)


def test_interrupted_sweep_resumes_from_its_chunks(tmp_path, capsys, monkeypatch):
    ref = tmp_path / "ref.h5"
    assert run(capsys, "montecarlo", T3, *ARGS, "-o", ref)[0] == 0
    calls = []
    real = mcstage._worker

    def flaky(task):
        if len(calls) == 3:
            raise KeyboardInterrupt  # killed after three chunks
        calls.append(task[6])
        return real(task)

    ck = tmp_path / "ck"
    out = tmp_path / "out.h5"
    monkeypatch.setattr(mcstage, "_worker", flaky)
    rc, _, err = run(capsys, "montecarlo", T3, *ARGS, "--checkpoint", ck, "-o", out)
    assert rc == 1 and "interrupted" in err and not out.exists()
    assert len(list(ck.glob("chunk_*.npz"))) == 3
    calls.clear()
    monkeypatch.setattr(mcstage, "_worker", lambda t: (calls.append(t[6]), real(t))[1])
    rc, _, err = run(capsys, "montecarlo", T3, *ARGS, "--checkpoint", ck, "-o", out)
    assert rc == 0, err
    assert len(calls) == 2 * 3 - 3  # 2 points x 3 chunks, three already done
    for m, th in thetas(ref).items():
        np.testing.assert_array_equal(thetas(out)[m], th)
    assert not ck.exists()  # removed once the output is whole


def test_checkpoint_of_another_run_refused(tmp_path, capsys, monkeypatch):
    ck = tmp_path / "ck"

    def stop(task):
        raise KeyboardInterrupt

    monkeypatch.setattr(mcstage, "_worker", stop)
    run(capsys, "montecarlo", T3, *ARGS, "--checkpoint", ck, "-o", tmp_path / "a.h5")
    assert (ck / "manifest.json").exists()
    monkeypatch.undo()
    other = [a if a != "5" else "6" for a in ARGS]  # another seed
    rc, _, err = run(capsys, "montecarlo", T3, *other, "--checkpoint", ck, "-o",
                     tmp_path / "b.h5")
    assert rc == 2 and "different run" in err and not (tmp_path / "b.h5").exists()
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "x").write_text("mine")
    rc, _, err = run(capsys, "montecarlo", T3, *ARGS, "--checkpoint", tmp_path / "junk",
                     "-o", tmp_path / "c.h5")
    assert rc == 2 and "not a checkpoint" in err
    assert (tmp_path / "junk" / "x").read_text() == "mine"
    rc, _, err = run(capsys, "montecarlo", T3, *ARGS, "--scheduler", "tcp://127.0.0.1:1",
                     "-o", tmp_path / "d.h5")
    assert rc == 2 and "cannot connect" in err


def test_checkpoint_review_cases(tmp_path, capsys, monkeypatch):
    """Found in review: an output inside the checkpoint folder is refused; a corrupted
    chunk is run again; the same run from another working directory resumes (the key is
    the resolved scenario, not its path); bad --scheduler and --checkpoint give exit 2;
    removing the checkpoint deletes only its own files."""
    import shutil

    rc, _, err = run(capsys, "montecarlo", T3, *ARGS, "--checkpoint", tmp_path / "ck",
                     "-o", tmp_path / "ck" / "mc.h5")
    assert rc == 2 and "inside it" in err
    calls = []
    real = mcstage._worker

    def flaky(task):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(1)
        return real(task)

    ck = tmp_path / "ck"
    monkeypatch.setattr(mcstage, "_worker", flaky)
    run(capsys, "montecarlo", T3, *ARGS, "--checkpoint", ck, "-o", tmp_path / "a.h5")
    chunks = sorted(ck.glob("chunk_*.npz"))
    assert len(chunks) == 2
    chunks[0].write_bytes(chunks[0].read_bytes()[:300])  # truncated on disk
    monkeypatch.setattr(mcstage, "_worker", lambda t: (calls.append(2), real(t))[1])
    calls.clear()
    # from another directory, the scenario by another path
    other = tmp_path / "elsewhere"
    other.mkdir()
    shutil.copy(T3, other / "t3.toml")
    monkeypatch.chdir(other)
    (ck / "keep.txt").write_text("mine")
    rc, _, err = run(capsys, "montecarlo", "t3.toml", *ARGS, "--checkpoint", ck, "-o",
                     tmp_path / "a.h5")
    assert rc == 0, err
    assert len(calls) == 6 - 1  # the truncated chunk again, the intact one reused
    assert (ck / "keep.txt").read_text() == "mine" and not list(ck.glob("chunk_*"))
    monkeypatch.undo()
    rc, _, err = run(capsys, "montecarlo", T3, *ARGS, "--scheduler", "notanaddress", "-o",
                     tmp_path / "b.h5")
    assert rc == 2 and "--scheduler" in err
    f = tmp_path / "afile"
    f.write_text("x")
    rc, _, err = run(capsys, "montecarlo", T3, *ARGS, "--checkpoint", f / "sub", "-o",
                     tmp_path / "c.h5")
    assert rc == 2 and "--checkpoint" in err


_WORK = '''
import numpy as np
from fsrsim import scene

def field(k):
    """A numba parallel kernel (the shadow of a 40 x 5 m plate at 64 instants)."""
    x = np.linspace(-200.0, 200.0, 64)
    v = scene.rect_vertices(40.0, 5.0)[None] + np.stack([x, 0 * x], 1)[:, None]
    return scene.polygon_fields(v, np.array([0, 4]), np.array([1.0]), k, -1j)
'''

_MAIN = '''
import numpy as np, work
from pipeline import executor

if __name__ == "__main__":  # a forkserver's workers import the main module
    print("before", executor.pool_context().get_start_method())
    parent = work.field(3e-3)  # the parallel kernel in the parent: OpenMP threads alive
    import numba
    print("after", executor.pool_context().get_start_method(), numba.threading_layer())
    got = executor.run_tasks(work.field, [(i, 3e-3 * (1 + i)) for i in range(4)],
                             workers=2, progress=False)
    for i in range(4):
        assert np.allclose(got[i], work.field(3e-3 * (1 + i)), rtol=0, atol=1e-12), i
    assert np.array_equal(got[0], parent)
    print("ok")
'''


def test_pool_after_a_parallel_kernel_in_the_parent(tmp_path):
    """A local pool started after a numba parallel kernel ran in the parent: its workers
    run parallel kernels too and give the parent's numbers (a fork from a process with
    GNU OpenMP threads killed them: BrokenProcessPool). Before any such kernel the pool
    still forks (fast start)."""
    import os
    import subprocess
    import sys

    (tmp_path / "work.py").write_text(_WORK)
    (tmp_path / "main.py").write_text(_MAIN)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), root]))
    p = subprocess.run([sys.executable, str(tmp_path / "main.py")], env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    lines = p.stdout.split()
    assert lines[:2] == ["before", "fork"] and lines[-1] == "ok", p.stdout
    # TBB survives a fork; GNU OpenMP and workqueue do not
    assert lines[2:4] == ["after", "fork" if lines[4] == "tbb" else "forkserver"], p.stdout
