"""A run directory: where each of its files lives, and how they are written, locked and read back.

Layout (the one place that names them; studies, benchmarks and tests ask :class:`RunDir`):

- ``config.json``: every setting, resolved;
- ``metrics.csv``: one row per episode (:data:`METRICS`);
- ``tensorboard/``: TensorBoard scalars;
- ``checkpoint.pt``: the resumable state, every ``checkpoint_every`` episodes;
- ``checkpoints/episode_NNNNNN.pt``: kept snapshots, every ``snapshot_every`` episodes;
- ``final.pt``: the state after the last episode;
- ``eval_<scenes>[_deterministic][_limitN].json``: ``qnav eval`` results (a partial evaluation,
  ``--limit N``, has its own name and never replaces the full one);
- ``train.lock``: held (``flock``) by the one trainer writing into the directory; holds its PID.

Crash safety: a run killed at any moment (``kill -9``) resumes without losing or duplicating an
episode. Checkpoints and rewritten files go through a temporary file (unique per writer, removed if
the write fails) and ``os.replace``; CSV rows are appended and fsynced one at a time, and on resume
the CSV is cut back to the episodes the checkpoint holds, after checking that they are episodes
``0 .. N-1`` in order.

Checkpoints are loaded with ``torch.load(weights_only=True)``: a file crafted to run code when
unpickled is refused, not executed. A checkpoint that is unreadable, lacks a checkpoint's keys, or
was written by a run with other settings than ``config.json`` raises :class:`RunDirError` naming
the file.

Digests: every checkpoint carries the SHA-256 of its own bytes, in the zip archive's comment (the
last bytes of the file: ``torch.save`` writes a zip archive, and ``torch.load`` and every zip reader
skip the comment), checked on every load, so any changed byte is found: torch's reader checks no
CRC, and 19 of 20 random 64-byte garblings used to load. A garbled checkpoint is skipped, with a line
naming it, for the next good one (``final.pt``, then the newest snapshot), or refused if there is none.
Each checkpoint also holds the SHA-256 of the ``metrics.csv`` rows it covers (``metrics_sha256``),
checked on resume: an edited row is refused, not kept. Checkpoints written before digests existed
(no comment) still load, unchecked.

The lock file is opened without following a symbolic link (``O_NOFOLLOW``) and must be a regular
file; the temporary files removed when the lock is taken are only those qnav itself names
(``.NAME.PID.HEX8.tmp``) of writers that are gone.
"""

from __future__ import annotations

import csv
import glob
import hashlib
import io
import json
import os
import re
import shutil
import stat
import sys
import uuid
from pathlib import Path

import torch

from .config import SCHEDULE_SETTINGS, TrainConfig
from .diagnostics import COLUMNS as DIAGNOSTIC_COLUMNS

BASE_METRICS = (
    "episode",
    "return",
    "entropy",
    "policy_loss",
    "value_loss",
    "steps",
    "goal",
    "collision",
    "near_miss",
    "ped_speed",
    "ped_distance",
    "circuits",
    "shots",
    "wall_seconds",
)
# The episode's estimated QPU time (qnav.backends.qpu_time.QPUMeter; backend 'device' with shots, else NaN), then
# the critic diagnostics (qnav.diagnostics), after the columns above; NaN where they do not apply. Files
# written before these columns existed resume with them left empty (studies read an empty cell as NaN).
COST_COLUMNS = ("est_qpu_seconds",)
# Then what the learner saw and how far PPO moved: the return of the rewards it learnt from (with
# --shaping, the shaped ones; else the env's, the "return" column), and PPO's approximate KL and clipped
# share of its last minibatch step and the minibatch steps it took (NaN for A2C).
LEARNER_COLUMNS = ("shaped_return", "approx_kl", "clip_fraction", "ppo_steps")
METRICS = BASE_METRICS + COST_COLUMNS + DIAGNOSTIC_COLUMNS + LEARNER_COLUMNS
# Keys every checkpoint the trainer writes has; a file without them is not a qnav checkpoint.
CHECKPOINT_KEYS = ("episode", "agent", "optimizer", "config")


class RunDirError(ValueError):
    """The run directory cannot be used as asked (locked, inconsistent, corrupt or foreign files).
    The message is one line naming the file; the CLI prints it and exits 2."""


class ForeignCheckpoint(RunDirError):
    """A readable checkpoint written by another run (other settings than ``config.json``)."""


# A checkpoint's digest: the zip archive's comment, ``qnav-sha256:`` and the hex SHA-256 of the file as
# torch wrote it (comment length 0). The end of central directory record (PKWARE's APPNOTE.TXT, 4.3.16)
# is the archive's last 22 bytes plus its comment; the comment's length is its last 2 bytes.
DIGEST_PREFIX = b"qnav-sha256:"
_DIGEST_LENGTH = len(DIGEST_PREFIX) + 64
_END_RECORD = b"PK\x05\x06"
_END_RECORD_SIZE = 22
# qnav's temporary files: ``.NAME.PID.HEX8.tmp`` (_tmp_name); nothing else is ever removed as stale
TMP_PATTERN = re.compile(r"^\.(?P<name>.+)\.(?P<pid>[0-9]+)\.[0-9a-f]{8}\.tmp$")


def _tmp_name(path: Path) -> Path:
    # Unique per writer (PID) and per call, so two writers never share a temporary file.
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


def with_digest(data: bytes) -> bytes:
    """``torch.save``'s bytes with their SHA-256 as the zip comment (:func:`check_digest` reads it)."""
    end = len(data) - _END_RECORD_SIZE
    if data[end : end + 4] != _END_RECORD or data[-2:] != b"\x00\x00":
        raise ValueError("not a zip archive without a comment: cannot add a digest")
    comment = DIGEST_PREFIX + hashlib.sha256(data).hexdigest().encode()
    return data[:-2] + len(comment).to_bytes(2, "little") + comment


def check_digest(data: bytes) -> bool | None:
    """True if ``data`` carries a digest that matches it, None if it carries none (an archive that
    ends in an empty comment: written before digests existed); raises ``ValueError`` saying what
    does not match otherwise."""
    end = len(data) - _END_RECORD_SIZE
    if data[end : end + 4] == _END_RECORD and data[-2:] == b"\x00\x00":
        return None
    start = len(data) - _DIGEST_LENGTH
    record = start - _END_RECORD_SIZE
    if (
        record < 0
        or data[record : record + 4] != _END_RECORD
        or data[start - 2 : start] != _DIGEST_LENGTH.to_bytes(2, "little")
        or not data[start:].startswith(DIGEST_PREFIX)
    ):
        raise ValueError(
            "its end (the zip archive's end record and qnav's digest) is not as written: truncated or garbled"
        )
    original = data[: start - 2] + b"\x00\x00"
    if hashlib.sha256(original).hexdigest().encode() != data[start + len(DIGEST_PREFIX) :]:
        raise ValueError("its SHA-256 differs from the digest it was written with")
    return True


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` all at once: readers see the old file or the new one, never half.
    A failed write removes its temporary file and leaves ``path`` as it was."""
    path = Path(path)
    tmp = _tmp_name(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_torch_save(obj, path: Path) -> None:
    """``torch.save(obj)`` to ``path`` atomically, with the file's digest (:func:`with_digest`)."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    atomic_write_bytes(path, with_digest(buffer.getvalue()))


def load_checked(path: Path):
    """``torch.load(path, weights_only=True)`` after checking the file's digest; raises
    :class:`RunDirError` naming the file if it is garbled, truncated or no checkpoint."""
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise RunDirError(f"{path} is unreadable ({err.strerror or err})") from None
    if _END_RECORD not in data[-(_END_RECORD_SIZE + 0xFFFF) :]:  # no zip archive's end within reach of the end
        raise RunDirError(f"{path} is unreadable: truncated, corrupt or not a qnav checkpoint (no zip archive end)")
    try:
        check_digest(data)
    except ValueError as err:
        raise RunDirError(f"{path} is garbled: {err}") from None
    try:
        return torch.load(io.BytesIO(data), weights_only=True)
    except Exception as err:  # torch raises several types for truncated or crafted files
        raise RunDirError(
            f"{path} is unreadable: truncated, corrupt or not a qnav checkpoint ({type(err).__name__})"
        ) from None


def remove_scratch_of_dead(parent, prefix: str) -> None:
    """Remove the scratch directories ``<prefix><PID>...`` in ``parent`` (a run being copied or replayed
    beside its final place) whose process ``PID`` is gone: what a kill midway left. A live process's
    directory stays, and so does a symbolic link or a file of that name."""
    for stale in Path(parent).glob(f"{glob.escape(prefix)}*"):
        pid = re.match(r"[0-9]+", stale.name[len(prefix) :])
        if pid and stale.is_dir() and not stale.is_symlink() and not pid_alive(int(pid[0])):
            shutil.rmtree(stale, ignore_errors=True)


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists (one this process may not signal counts as existing)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return pid > 0  # a process we may not signal still exists
    return True


def normalised(config: dict) -> dict:
    """``config`` as JSON reads it back (config.json has lists where a checkpoint may have tuples), for comparisons."""
    return json.loads(json.dumps(config, sort_keys=True, default=str))


class RunDir:
    CONFIG = "config.json"
    METRICS_FILE = "metrics.csv"
    CHECKPOINT = "checkpoint.pt"
    FINAL = "final.pt"
    SNAPSHOTS = "checkpoints"
    TENSORBOARD = "tensorboard"
    LOCK = "train.lock"

    def __init__(self, path):
        self.path = Path(path)
        self.config_path = self.path / self.CONFIG
        self.metrics_path = self.path / self.METRICS_FILE
        self.checkpoint_path = self.path / self.CHECKPOINT
        self.final_path = self.path / self.FINAL
        self.snapshots = self.path / self.SNAPSHOTS
        self.tensorboard = self.path / self.TENSORBOARD
        self.lock_path = self.path / self.LOCK
        self._lock_file = None
        self.loaded_path: Path | None = None  # the file load_checkpoint's state came from
        self.loaded_rows: tuple[int, str | None] | None = None  # its episodes and metrics digest

    def snapshot_path(self, episode: int) -> Path:
        return self.snapshots / f"episode_{episode:06d}.pt"

    def snapshot_episodes(self) -> list[int]:
        """The episodes of the kept snapshots (``checkpoints/episode_NNNNNN.pt``), in order."""
        return sorted(int(p.stem.split("_")[1]) for p in self.snapshots.glob("episode_*.pt"))

    def eval_path(self, scenes: str = "test", *, deterministic: bool = False, limit: int | None = None) -> Path:
        """Where ``qnav eval`` saves its result for these settings."""
        name = f"eval_{scenes}{'_deterministic' if deterministic else ''}"
        if limit is not None:
            name += f"_limit{limit}"  # a partial evaluation never replaces the full one
        return self.path / f"{name}.json"

    def agent_sha256(self) -> str | None:
        """SHA-256 of the file an evaluation loads the agent from (``final.pt``, else ``checkpoint.pt``, else
        the newest snapshot, as :meth:`load_checkpoint` with ``final_first`` tries them), or None if there is
        none. A saved evaluation carries it (``agent_sha256``), so that one made of another agent (a run
        extended since: a new ``final.pt``) is never reused as this agent's."""
        paths = [p for p in (self.final_path, self.checkpoint_path) if p.exists()]
        if not paths and self.snapshots.is_dir():
            paths = sorted(self.snapshots.glob("episode_*.pt"), reverse=True)
        return hashlib.sha256(paths[0].read_bytes()).hexdigest() if paths else None

    def saved_eval(self, scenes: str = "test", *, deterministic: bool = False, limit: int | None = None) -> dict | None:
        """The saved evaluation with these settings (:func:`read_eval`) if it evaluated the run's current agent
        (:meth:`agent_sha256`), else None: none saved, or one saved of another agent (the run was extended or
        its checkpoint replaced since) or before evaluations named their agent."""
        path = self.eval_path(scenes, deterministic=deterministic, limit=limit)
        if not path.exists():
            return None
        saved = read_eval(path)  # RunDirError naming the file if it is garbled
        return saved if saved.get("agent_sha256") == self.agent_sha256() else None

    # -- the trainer's lock ----------------------------------------------------------------
    def acquire_lock(self) -> None:
        """Take the directory for one trainer (creating it), or raise :class:`RunDirError` naming
        the trainer that holds it. The lock is an ``flock`` on ``train.lock``: the kernel drops it
        when its holder dies, so a killed trainer's lock is simply taken over."""
        import fcntl

        self.path.mkdir(parents=True, exist_ok=True)
        flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK
        try:
            fd = os.open(self.lock_path, flags, 0o644)
        except OSError as err:
            if self.lock_path.is_symlink():  # ELOOP: O_NOFOLLOW met a symbolic link
                raise RunDirError(
                    f"{self.lock_path} is a symbolic link; qnav does not follow it (it would write into its "
                    "target): remove the link"
                ) from None
            raise RunDirError(f"cannot open {self.lock_path} ({err.strerror or err})") from None
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise RunDirError(f"{self.lock_path} is not a regular file; remove it")
        os.set_blocking(fd, True)
        f = os.fdopen(fd, "r+")
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "unknown"
            f.close()
            raise RunDirError(
                f"{self.path} is in use by another qnav train (PID {holder}, lock {self.lock_path}); "
                "wait for it to finish or stop it"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        self._lock_file = f
        self._remove_stale_tmp()

    def release_lock(self) -> None:
        if self._lock_file is not None:
            self._lock_file.close()  # closing drops the flock
            self._lock_file = None

    def _remove_stale_tmp(self) -> None:
        """Temporary files of writers that died mid-write: only qnav's own names (``.NAME.PID.HEX8.tmp``,
        :data:`TMP_PATTERN`), regular files, of a process that is gone. A user's ``notes.tmp`` stays."""
        for folder in (self.path, self.snapshots):
            for tmp in folder.glob(".*.tmp") if folder.is_dir() and not folder.is_symlink() else ():
                match = TMP_PATTERN.match(tmp.name)
                if match is None or tmp.is_symlink() or not tmp.is_file():
                    continue
                pid = int(match["pid"])
                if pid == os.getpid() or not pid_alive(pid):
                    tmp.unlink(missing_ok=True)

    # -- config ------------------------------------------------------------------------------
    def exists(self) -> bool:
        return self.config_path.exists()

    def write_config(self, config: dict) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(self.config_path, (json.dumps(config, indent=2) + "\n").encode())

    def read_config(self) -> dict:
        try:
            config = json.loads(self.config_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise RunDirError(f"{self.config_path} is unreadable ({_first_line(err)})") from None
        if not isinstance(config, dict):
            raise RunDirError(f"{self.config_path} does not hold a qnav run configuration")
        return config

    # -- metrics -----------------------------------------------------------------------------
    def start_metrics(self, keep_episodes: int, digest: str | None = None) -> None:
        """(Re)write the CSV with the header and its first ``keep_episodes`` rows, after checking
        that those rows are episodes ``0 .. keep_episodes - 1`` in order with numeric values and that
        they are the rows the checkpoint was written after: ``digest``, else the ``metrics_sha256`` of
        the checkpoint this object loaded last if it holds ``keep_episodes`` episodes (checkpoints
        written before digests have none). Rows after them, written after the checkpoint, are replayed
        and dropped."""
        if digest is None and self.loaded_rows is not None and self.loaded_rows[0] == keep_episodes:
            digest = self.loaded_rows[1]
        rows = self.read_metrics()
        for i, row in enumerate(rows[:keep_episodes]):
            bad = next((k for k in BASE_METRICS if not _is_number(row[k])), None)
            if bad is not None or float(row["episode"]) != i:
                what = f"has {bad}={row[bad]!r}" if bad is not None else f"is episode {row['episode']}"
                raise RunDirError(
                    f"{self.metrics_path}: row {i + 1} {what}, expected episode {i} (the checkpoint holds "
                    f"episodes 0-{keep_episodes - 1}); the file was edited or written by two runs, "
                    "start a new run directory"
                )
        if len(rows) < keep_episodes:
            raise RunDirError(
                f"{self.metrics_path} holds {len(rows)} complete episodes but the checkpoint has "
                f"{keep_episodes}; the run directory is inconsistent"
            )
        if digest is not None and self.metrics_digest(keep_episodes) != digest:
            raise RunDirError(
                f"{self.metrics_path}: rows 1-{keep_episodes} differ from those the checkpoint was written after "
                "(their SHA-256 does not match); the file was edited, start a new run directory"
            )
        out = io.StringIO()
        writer = csv.DictWriter(out, fieldnames=METRICS, lineterminator="\n", extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows[:keep_episodes])
        data = out.getvalue().encode()
        atomic_write_bytes(self.metrics_path, data)
        self._digest_rows(data.splitlines(keepends=True)[1:])

    def _digest_rows(self, lines) -> None:
        self._metrics_hash, self._metrics_rows = hashlib.sha256(), 0
        for line in lines:
            self._metrics_hash.update(line)
            self._metrics_rows += 1

    def append_metrics(self, row: dict) -> None:
        self.append_metrics_rows([row])

    def append_metrics_rows(self, rows: list[dict]) -> None:
        """Append ``rows`` to ``metrics.csv`` in one write and one fsync (an update's episodes together)."""
        out = io.StringIO()
        csv.DictWriter(out, fieldnames=METRICS, lineterminator="\n").writerows(rows)
        data = out.getvalue().encode()
        with open(self.metrics_path, "ab") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if getattr(self, "_metrics_hash", None) is not None:  # SHA-256 is streamed: the rows' bytes in order
            self._metrics_hash.update(data)
            self._metrics_rows += len(rows)

    def metrics_digest(self, episodes: int) -> str:
        """SHA-256 (hex) of the first ``episodes`` data rows of ``metrics.csv`` as its bytes hold them
        (the header aside); kept up to date by :meth:`append_metrics_rows`, else read from the file."""
        if getattr(self, "_metrics_hash", None) is not None and self._metrics_rows == episodes:
            return self._metrics_hash.hexdigest()
        lines = self._metrics_bytes().splitlines(keepends=True)[1 : episodes + 1]
        if len(lines) < episodes:
            raise RunDirError(f"{self.metrics_path} holds {len(lines)} rows, fewer than the {episodes} episodes done")
        digest = hashlib.sha256()
        for line in lines:
            digest.update(line)
        return digest.hexdigest()

    def _metrics_bytes(self) -> bytes:
        try:
            return self.metrics_path.read_bytes()
        except FileNotFoundError:
            return b""
        except OSError as err:
            raise RunDirError(f"{self.metrics_path} is unreadable ({err.strerror or err})") from None

    def read_metrics(self) -> list[dict]:
        """Complete rows only: a line cut short by a kill is dropped."""
        if not self.metrics_path.exists():
            return []
        try:
            text = self._metrics_bytes().decode("utf-8")
        except UnicodeDecodeError as err:
            raise RunDirError(
                f"{self.metrics_path} is garbled: byte {err.start} is not UTF-8 text; the file was damaged, "
                "start a new run directory"
            ) from None
        lines = text.splitlines(keepends=True)
        if lines and not lines[-1].endswith("\n"):
            lines = lines[:-1]
        rows = list(csv.DictReader(lines))
        return [r for r in rows if None not in r.values() and all(k in r for k in BASE_METRICS)]

    # -- checkpoints ---------------------------------------------------------------------------
    def save_checkpoint(self, state: dict, snapshot: bool = False, final: bool = False) -> None:
        """Write ``state`` (with the digest of the ``metrics.csv`` rows of its episodes) as ``checkpoint.pt``,
        and as a snapshot / ``final.pt`` if asked."""
        state = {**state, "metrics_sha256": self.metrics_digest(state["episode"])}
        atomic_torch_save(state, self.checkpoint_path)
        if snapshot:
            self.snapshots.mkdir(exist_ok=True)
            atomic_torch_save(state, self.snapshot_path(state["episode"]))
        if final:
            atomic_torch_save(state, self.final_path)

    def read_checkpoint(self, path: Path) -> dict:
        """One checkpoint file, checked: loadable with ``weights_only=True``, a qnav checkpoint, and
        written by this run (its stored config equals ``config.json``, ``episodes`` aside)."""
        state = load_checked(path)
        if (
            not isinstance(state, dict)
            or any(k not in state for k in CHECKPOINT_KEYS)
            or not isinstance(state["config"], dict)
        ):
            raise RunDirError(f"{path} is not a qnav checkpoint (it lacks {', '.join(CHECKPOINT_KEYS)})")
        if self.exists():
            ours, theirs = normalised(self.read_config()), normalised(state["config"])
            # Settings both know (a field added by a newer qnav is not a different run), episodes aside, and
            # the schedules' later part, which a resumed run may change (TrainConfig.check_resume checks it).
            common = sorted((set(ours) & set(theirs)) - {"episodes", *SCHEDULE_SETTINGS})
            key = next((k for k in common if ours[k] != theirs[k]), None)
            if key is not None:
                raise ForeignCheckpoint(
                    f"{path} belongs to another run: it was written with {key}={theirs[key]!r}, "
                    f"{self.config_path} says {ours[key]!r}"
                )
            self._check_played_schedule(path, state, ours, theirs)
        return state

    def _check_played_schedule(self, path: Path, state: dict, ours: dict, theirs: dict) -> None:
        """A checkpoint whose schedule settings differ from ``config.json``'s belongs to this run only if
        ``config.json``'s schedule gives every episode it played the same learning rate and entropy bonus (a
        run resumed under a later decay, TrainConfig.check_resume); else it is another run's."""
        changed = [k for k in SCHEDULE_SETTINGS if k in ours and k in theirs and ours[k] != theirs[k]]
        if not changed:
            return
        try:
            played = TrainConfig.from_dict(theirs)
            found = TrainConfig.from_dict({**theirs, **{k: ours[k] for k in changed}}).schedule_change(
                played, int(state["episode"])
            )
        except (TypeError, ValueError) as err:
            raise ForeignCheckpoint(f"{path}: its config is not this run's ({_first_line(err)})") from None
        if found is not None:
            episode, name, then, now = found
            raise ForeignCheckpoint(
                f"{path} belongs to another run: it played episode {episode} with the {name} {then!r}, "
                f"{self.config_path}'s schedule ({', '.join(f'{k}={ours[k]!r}' for k in changed)}) gives {now!r}"
            )

    def load_checkpoint(self, final_first: bool = False, *, quiet: bool = False) -> dict | None:
        """The state to resume from (``checkpoint.pt``), or with ``final_first`` the trained agent
        to evaluate (``final.pt``, else ``checkpoint.pt``).

        A missing or garbled ``checkpoint.pt`` falls back to ``final.pt``, then to the newest good
        snapshot under ``checkpoints/``; for evaluation a missing or garbled ``final.pt`` falls back to
        ``checkpoint.pt`` only (an older snapshot is another agent), or to the snapshots if neither
        exists. Each file skipped is named in one line on stderr (unless ``quiet``). ``None`` only for a run that has no
        checkpoint and no episodes yet; a run with episodes but no usable checkpoint raises
        :class:`RunDirError`, and so does a checkpoint of another run (it is never skipped).
        """
        snapshots = sorted(self.snapshots.glob("episode_*.pt"), reverse=True) if self.snapshots.is_dir() else []
        if final_first:
            main = [p for p in (self.final_path, self.checkpoint_path) if p.exists()]
            order = main or snapshots
        else:
            order = [p for p in (self.checkpoint_path, self.final_path) if p.exists()] + snapshots
        skipped = []
        self.loaded_path = None
        for path in order:
            try:
                state = self.read_checkpoint(path)
            except ForeignCheckpoint:
                raise
            except RunDirError as err:
                skipped.append(str(err))
                continue
            if skipped and not quiet:
                print(f"qnav: {'; '.join(skipped)}; using {path} (episode {state['episode']})", file=sys.stderr)
            self.loaded_path = path  # which file the state came from (load-time checks name it)
            self.loaded_rows = (state["episode"], state.get("metrics_sha256"))  # what start_metrics checks
            return state
        if skipped:
            raise RunDirError("; ".join(skipped) + ("" if len(skipped) == 1 else " (no good checkpoint is left)"))
        if self.read_metrics():
            raise RunDirError(
                f"{self.path} has episodes in {self.METRICS_FILE} but no checkpoint to resume them from "
                f"({self.CHECKPOINT}, {self.FINAL} and {self.SNAPSHOTS}/ are missing); start a new run directory"
            )
        return None

    def fork(self, source, episode: int) -> None:
        """Start this (new) run directory as the run in ``source`` was after ``episode`` episodes: its kept
        snapshot of that episode (``checkpoints/episode_NNNNNN.pt``, digest checked) becomes ``checkpoint.pt``
        here, with the ``metrics.csv`` rows it covers (checked against the snapshot's ``metrics_sha256``) and
        the config the snapshot was written with as ``config.json``. The directory is built beside this one
        and renamed into place, so a failed or killed fork leaves nothing; ``source`` is left as it was.

        ``qnav train --resume`` then continues it, with more episodes or with a schedule changed only after
        ``episode`` (:meth:`qnav.config.TrainConfig.check_resume`). With ``episodes`` unchanged, and ``episode``
        the first of an update (as every snapshot of a run trained straight through is), the continued fork is
        the run that the new config trains from its first episode. TensorBoard scalars start at ``episode``;
        the earlier ones stay in ``source``."""
        source = source if isinstance(source, RunDir) else RunDir(source)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise RunDirError(f"{self.path} already holds a run; fork into a new directory")
        path = source.snapshot_path(episode)
        if not path.exists():
            kept = source.snapshot_episodes()
            raise RunDirError(f"{source.path} has no snapshot of episode {episode}; it keeps {kept or 'none'}")
        state = source.read_checkpoint(path)
        lines = source._metrics_bytes().splitlines(keepends=True)[: episode + 1]  # the header and its rows
        self.path.parent.mkdir(parents=True, exist_ok=True)
        building = RunDir(self.path.parent / f".{self.path.name}.fork-{os.getpid()}-{uuid.uuid4().hex[:8]}")
        try:
            building.path.mkdir()
            atomic_write_bytes(building.metrics_path, b"".join(lines))
            if len(lines) < episode + 1 or (
                state.get("metrics_sha256") is not None and building.metrics_digest(episode) != state["metrics_sha256"]
            ):
                raise RunDirError(
                    f"{source.metrics_path}: rows 1-{episode} are missing or differ from those {path} was written "
                    "after; not forked"
                )
            atomic_write_bytes(building.checkpoint_path, path.read_bytes())
            building.write_config(normalised(state["config"]))
            os.replace(building.path, self.path)  # an empty directory there is replaced; a full one refuses
        finally:
            shutil.rmtree(building.path, ignore_errors=True)

    def finish(self, episodes: int) -> None:
        """Make ``final.pt`` a readable copy of the last checkpoint once the run has all its
        ``episodes``: written if a kill came between the two, rewritten if it is unreadable."""
        if self.final_path.exists():
            try:
                if self.read_checkpoint(self.final_path)["episode"] == episodes:
                    return
            except RunDirError as err:
                print(f"qnav: {err}; rewriting it from {self.checkpoint_path}", file=sys.stderr)
        last = self.load_checkpoint()
        if last is not None and last["episode"] == episodes:
            atomic_torch_save(last, self.final_path)


def read_eval(path: Path) -> dict:
    """A saved ``qnav eval`` result (``eval_*.json``), checked: readable JSON holding a ``metrics`` dict;
    else :class:`RunDirError` naming the file."""
    try:
        saved = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise RunDirError(f"{path} is unreadable ({_first_line(err)}); delete it to evaluate the run again") from None
    if not isinstance(saved, dict) or not isinstance(saved.get("metrics"), dict):
        raise RunDirError(f"{path} is not a qnav evaluation (no metrics); delete it to evaluate the run again")
    return saved


def _is_number(text) -> bool:
    try:
        float(text)
    except (TypeError, ValueError):
        return False
    return True


def _first_line(err: Exception) -> str:
    return (str(err).splitlines() or [type(err).__name__])[0][:120]
