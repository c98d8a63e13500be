"""Output folders written whole or not at all: `fsr run`, `fsr replay` (pipeline.chain) and
`fsr record` (pipeline.record) refuse existing outputs before any work, write into a
staging folder of their own beside the folder, and move the files in only when all are
complete."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

from . import h5io


def refuse_existing(folder, names, overwrite, shown=None, inputs=()):
    """Refuse (OutputExists, exit 2) a folder that is a file, one of whose files names
    would replace one of the command's inputs (`refuse_inputs`), or, without overwrite,
    one that holds any of names; before any work."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise h5io.OutputExists(f"{shown or folder}: exists and is not a folder")
    for n in names:  # (a folder in an output's place had failed the move half-way, exit
        if (folder / n).is_dir():  # 1, the files before it already replaced)
            raise h5io.OutputExists(f"{folder / n}: is a folder where this command writes "
                                    "a file; move it away")
    refuse_inputs(folder, names, inputs)
    if not overwrite:
        for n in names:
            if (folder / n).exists():
                raise h5io.OutputExists(f"{folder / n}: exists; refusing to overwrite it "
                                        "without --overwrite")


def refuse_inputs(folder, names, inputs):
    """Refuse (OutputExists, exit 2) an output folder/name that is one of the inputs (the
    same file, by any path or link): the folder's move would replace, or remove, the file
    the command reads (`fsr run DIR/summary.json --out DIR --overwrite` had replaced its
    own scenario)."""
    folder = Path(folder)
    for n in names:
        p = folder / n
        if not p.is_file():
            continue
        for q in inputs:
            if q is not None and Path(q).is_file() and os.path.samefile(p, q):
                raise h5io.OutputExists(f"{p}: is this command's input ({q}); choose "
                                        "another output folder")


@contextlib.contextmanager
def staged_folder(folder, names, stale=(), shown=None, what="the outputs"):
    """A staging folder of this run's own beside folder (``.NAME.partial-XXXX``, never
    another run's) for the files `names`. When the block ends normally, each of names
    written there replaces folder's, those not written and the `stale` ones (a previous
    run's files this one does not make) are removed from folder; when it raises, folder is
    left as it was. The staging folder is removed either way."""
    folder = Path(folder)
    made = [p for p in [folder.parent, *folder.parent.parents] if not p.exists()]
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=f".{folder.name}.partial-", dir=folder.parent))
    except OSError as exc:
        _remove_empty(made)
        raise h5io.InputError(f"{shown or folder}: cannot write {what} here ({exc})") from None
    done = False
    try:
        yield stage
        folder.mkdir(parents=True, exist_ok=True)
        for n in names:
            if (stage / n).exists():
                os.replace(stage / n, folder / n)
            else:
                (folder / n).unlink(missing_ok=True)
        for n in stale:
            if n not in names:
                (folder / n).unlink(missing_ok=True)
        done = True
    finally:
        shutil.rmtree(stage, ignore_errors=True)
        if not done:  # the parent folders this run made, left as they were
            _remove_empty(made)


def _remove_empty(folders):
    """Remove these folders (deepest first) where they are empty."""
    for p in folders:
        try:
            p.rmdir()
        except OSError:
            pass
