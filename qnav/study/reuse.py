"""Runs shared between studies: a finished run with a run's exact configuration, found in another
study's folder and copied instead of trained again (kill-safe, and safe against a second copier)."""

from __future__ import annotations

import os
import sys
import uuid
from pathlib import Path

from ..config import TrainConfig
from ..rundir import RunDir, normalised, remove_scratch_of_dead

COPIED_FROM = "copied_from.txt"  # in a run directory copied from another study: the source folder


def same_config(saved: dict, config: dict) -> bool:
    """True if a saved ``config.json`` resolves to exactly ``config``. A setting added since the saved
    run was made takes its default, which reproduces the old behaviour (``TrainConfig``). The env
    settings must match as written: ``TrainConfig`` merges today's training env defaults into any env
    it is given, which would make a run trained under older env defaults look equal. A start file
    (``init_from``, a checkpoint) is the same if its content is (:func:`same_start`), wherever it lies:
    each study keeps its starts in its own folder."""
    try:
        resolved = normalised(TrainConfig.from_dict(saved).to_dict())
    except (TypeError, ValueError):  # a key this version does not know: another configuration
        return False
    wanted = normalised(config)
    if normalised(saved.get("env")) != normalised(config.get("env")):
        return False
    theirs, mine = resolved.pop("init_from", None), wanted.pop("init_from", None)
    return resolved == wanted and (theirs == mine or same_start(theirs, mine))


def same_start(a, b) -> bool:
    """True if ``a`` and ``b`` name start files (not ``INIT_FROM``'s keywords) that both exist and hold the
    same bytes (SHA-256)."""
    import hashlib

    from ..config import INIT_FROM

    if not (isinstance(a, str) and isinstance(b, str)) or a in INIT_FROM or b in INIT_FROM:
        return False
    paths = Path(a), Path(b)
    if not all(p.is_file() for p in paths):
        return False
    digest_a, digest_b = (hashlib.sha256(p.read_bytes()).hexdigest() for p in paths)
    return digest_a == digest_b


def find_equal_run(config: dict, studies) -> Path | None:
    """A finished run (``final.pt`` written) under ``<study>/runs/**/seed<seed>/`` of one of the
    ``studies`` folders whose configuration equals ``config``; the first in the order given, else None.
    Any depth under ``runs/``: the yield-noise study keeps its runs by stage and variant
    (``runs/main/<variant>/seed<k>``), the other studies by variant (``runs/<variant>/seed<k>``).

    Training is deterministic given the configuration (seeded scenes, actions and initialisation; the
    resume test checks an interrupted run against an unbroken one), so such a run is the run this
    study would train."""
    for study in studies:
        for candidate in sorted(Path(study).glob(f"runs/**/seed{config['seed']}")):
            run = RunDir(candidate)
            if not (run.exists() and run.final_path.exists()):
                continue
            try:
                saved = run.read_config()
            except ValueError:  # RunDirError: unreadable, not a qnav run
                continue
            if same_config(saved, config):
                return candidate
    return None


def copy_equal_run(run_dir: Path, config: dict, studies) -> Path | None:
    """Copy a finished run with this configuration from another study into ``run_dir`` (which must
    not exist yet), so that it is not trained again; its test-grid evaluations come with it.

    The copy is written beside ``run_dir`` under a name of this process's own and renamed into place,
    so neither a kill nor a second study copying the same run at once leaves a half copy: the second
    rename fails, and its copy is removed. Copies left by killed processes are removed too.
    ``copied_from.txt`` names the run that was trained (the source's own source, for a copy of a
    copy). A copy that fails (a source removed meanwhile, a full disk) is removed and the run is
    trained instead. Returns the source, or None when nothing was copied."""
    import shutil

    run_dir = Path(run_dir)
    if run_dir.exists():
        return None
    source = find_equal_run(config, studies)
    if source is None:
        return None
    remove_scratch_of_dead(run_dir.parent, f".{run_dir.name}.copying-")
    link = next((p for p in [source, *source.rglob("*")] if p.is_symlink()), None)
    if link is not None:  # copytree would copy the link's target as a regular file
        print(
            f"qnav: --reuse: not copying {source}: {link} is a symbolic link; training the run instead", file=sys.stderr
        )
        return None
    partial = run_dir.with_name(f".{run_dir.name}.copying-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    origin = source / COPIED_FROM
    trained = origin.read_text().strip() if origin.exists() else str(source.resolve())
    try:
        run_dir.parent.mkdir(parents=True, exist_ok=True)
        # symlinks=True: a link that appeared since the check above is copied as a link, never followed
        shutil.copytree(source, partial, symlinks=True, ignore=shutil.ignore_patterns(RunDir.LOCK, ".*.tmp"))
        (partial / COPIED_FROM).write_text(f"{trained}\n")
        os.replace(partial, run_dir)
    except OSError as err:  # shutil.Error too; or run_dir appeared meanwhile (another copier won)
        shutil.rmtree(partial, ignore_errors=True)
        if not run_dir.exists():
            print(f"qnav: could not copy {source} ({err}); training the run instead", file=sys.stderr)
        return None
    return source


__all__ = ["COPIED_FROM", "copy_equal_run", "find_equal_run", "same_config"]
