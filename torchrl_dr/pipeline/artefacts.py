"""Content-addressed stage artefacts: run once, skip when present, resume after a crash.

Every pipeline stage writes its artefact into a directory named ``<stage>-<hash>`` where the hash
covers the stage's own settings and the hashes of the stages it consumes. So:

* a rerun of the same config finds the finished directories and skips those stages;
* changing a setting re-runs exactly the stages that depend on it (the old artefacts stay);
* several runs of a sweep pointed at one ``artefact_dir`` compute shared stages once. A
  file lock serialises concurrent runs of the same stage (joblib / SLURM jobs).

A stage is finished when its directory holds ``meta.json`` (written last, atomically). A stage
interrupted mid-way leaves only ``<dir>.tmp``, which the next run deletes and recomputes (stages
that checkpoint internally may keep their checkpoints under ``<dir>.work``).

Integrity: ``meta.json`` records the size and sha256 of every file of the artefact (memmap
dataset files, model / actor / loss files, logs) under ``files``, and its own checksum under
``meta_sha256``. Before a finished artefact is reused every record is checked; a missing,
truncated, altered or unexpected file, or a meta.json that is unreadable or does not match its
checksum, is reported (``[corrupt]``), the directory is moved aside to ``<dir>.corrupt`` and
the stage is recomputed: a damaged artefact is never silently reused.

A shared directory that others can write into: an artefact is refused (:class:`UnsafeArtefactError`,
naming the file) before anything of it is read when it is or holds a symbolic link or a special file,
when its ``meta.json`` records a file outside it (``../``, an absolute path), or when its
directory name is not ``<stage>-<hash of the key in its meta.json>``; a lock, a ``.tmp`` or a
``.work`` entry that is a symbolic link is refused too, so nothing outside ``root`` is read or
written through one. A lock file records its holder (pid, host, time); one left by a process that
died is taken over (the kernel released its ``flock``), reported, and removed on release.

The store appends one line per stage started (``run``) and finished (``done``) to
``<root>/.stage_log.jsonl`` (:data:`STAGE_LOG`), so a sweep can check that no finished artefact was
ever computed again.

Cost of a resumed stage: every attempt at a stage keeps a record of what it has spent so far (wall
and CPU seconds, peak RSS) in ``<dir>.work/.attempt-<pid>-<ns>.json``, written on entry and every
``heartbeat_every`` seconds, so an attempt killed with SIGKILL leaves its cost behind. The
``wall_s`` / ``cpu_s`` of ``meta.json`` are summed over the attempts (the work an interrupted
attempt did after its last checkpoint included: it was paid), ``attempts`` counts them, and
``uncounted_attempts`` counts earlier attempts the stage log shows but that left no record (an
older version, or a damaged record): the recorded cost is then a lower bound.

Storage faults: an ``OSError`` of a full or failing disk (ENOSPC, EIO, EDQUOT, EROFS, EFBIG) while
an artefact is written ends the run with an ``OSError`` naming the file (or the artefact); the
partial ``<dir>.tmp`` never counts as finished, so the next run recomputes it.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import math
import os
import shutil
import socket
import stat
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchrl_dr.checkpointing import file_digest
from torchrl_dr.pipeline.timing import StageTimer

__all__ = ["Artefact", "ArtefactPaths", "ArtefactStore", "UnsafeArtefactError", "artefact_paths", "attempt_records",
           "attempts_of_last_computation", "check_artefact_root", "config_hash", "holder_words", "lock_file",
           "lock_holder", "logged_attempts", "verify_artefact"]

#: errno values of a full or failing disk: a write that fails with one ends the run naming the file
STORAGE_ERRNOS = frozenset({errno.ENOSPC, errno.EIO, errno.EDQUOT, errno.EROFS, errno.EFBIG})


class UnsafeArtefactError(ValueError):
    """An entry of the artefact directory that is refused: it could make a run read or write outside it,
    or it is not the artefact its name says (the message names the file and what was expected)."""


def _canonical(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _canonical(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, (list, tuple)):
        return [_canonical(v) for v in obj]
    if isinstance(obj, float) and obj.is_integer():
        return int(obj)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise ValueError(f"cannot hash config value {obj!r} of type {type(obj).__name__}")


def config_hash(key: Mapping[str, Any]) -> str:
    """Returns a short stable hash of a JSON-able mapping (order of keys does not matter).

    Args:
        key: the settings that determine an artefact.

    Returns:
        12 hexadecimal characters.
    """
    blob = json.dumps(_canonical(key), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


@dataclass(frozen=True)
class ArtefactPaths:
    """Where a store keeps everything of one artefact ``<stage>-<config_hash(key)>``.

    Attributes:
        name: the artefact's name, ``<stage>-<hash>``.
        key_hash: ``<hash>``, :func:`config_hash` of its key.
        final: the finished artefact's directory (with ``meta.json``).
        work: ``<final>.work``, the resumable checkpoints and attempt records, kept across attempts.
        tmp: ``<final>.tmp``, where a running attempt writes the artefact's files.
        corrupt: ``<final>.corrupt``, a damaged artefact set aside for inspection.
    """

    name: str
    key_hash: str
    final: Path
    work: Path
    tmp: Path
    corrupt: Path


def artefact_paths(root: Path | str, stage: str, key: Mapping[str, Any]) -> ArtefactPaths:
    """The paths of the artefact of ``stage`` with settings ``key`` in the store at ``root``
    (computed only: nothing is read or created).

    Args:
        root: the store's root directory.
        stage: stage name (alphanumeric with ``-`` or ``_``).
        key: every setting the artefact depends on.

    Raises:
        ValueError: when ``stage`` is not a file-name-safe name.
    """
    if not stage.replace("_", "").replace("-", "").isalnum():
        raise ValueError(f"stage name must be alphanumeric with - or _, got {stage!r}")
    key_hash = config_hash(key)
    name = f"{stage}-{key_hash}"
    final = Path(root) / name
    return ArtefactPaths(name, key_hash, final, *(final.with_name(name + suffix) for suffix in (".work", ".tmp", ".corrupt")))


@dataclass(frozen=True)
class Artefact:
    """A finished stage output.

    Attributes:
        stage: stage name.
        path: directory holding the stage's files.
        key_hash: hash of the settings that produced it.
        meta: what the stage reported (e.g. ``queries``: true-simulator queries it made),
            plus ``key`` (the settings) and ``wall_s`` / ``peak_rss_mb``.
        skipped: True when this run found it finished and did not recompute it.
    """

    stage: str
    path: Path
    key_hash: str
    meta: dict[str, Any]
    skipped: bool

    @property
    def queries(self) -> int:
        """True-simulator queries this stage made (0 for stages that never touch P^o)."""
        return int(self.meta.get("queries", 0))


#: the append-only log (in the store's root) of every stage started and finished
STAGE_LOG = ".stage_log.jsonl"
#: the name prefix of an attempt's cost record in a stage's ``<dir>.work``
ATTEMPT_PREFIX = ".attempt-"


class ArtefactStore:
    """Runs stages into content-addressed directories and logs their cost.

    Args:
        root: directory holding the artefact directories.
        timing_log: JSON file (in the run directory) that receives one entry per stage:
            wall time, peak RSS, whether it was skipped (a skipped stage reports the wall time
            and peak RSS of the run that computed it).
        log: callable used for one-line progress messages.
        heartbeat_every: seconds between the updates of a running attempt's cost record.
    """

    def __init__(self, root: Path | str, timing_log: Path | str | None = None,
                 log: Callable[[str], None] = print, heartbeat_every: float = 10.0) -> None:
        if not heartbeat_every > 0:
            raise ValueError(f"heartbeat_every must be > 0 seconds, got {heartbeat_every}")
        self.heartbeat_every = float(heartbeat_every)
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.timing_log = Path(timing_log) if timing_log is not None else None
        self.log = log
        self.entries: list[dict[str, Any]] = []
        #: artefacts found damaged (and recomputed) by this store: stage, artefact, problem
        self.corruptions: list[dict[str, Any]] = []

    @contextlib.contextmanager
    def _lock(self, name: str) -> Iterator[None]:
        """Holds ``.<name>.lock`` exclusively (``flock``); the file records the holder and is removed on release.

        The file is opened without following a symbolic link and never truncated through one. After
        the lock is taken the path must still be the locked file (a releasing holder unlinks it
        first; then the lock is taken again on the new file). A file that still holds a record was
        left by a holder that died (a live holder keeps its ``flock``): it is taken over and reported.
        """
        lock_path = lock_file(self.root, name)
        while True:
            try:
                fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0), 0o644)
            except OSError as err:
                what = "a symbolic link" if lock_path.is_symlink() else "not a lock file"
                raise UnsafeArtefactError(
                    f"lock file {lock_path} cannot be opened ({err.strerror}): it is {what}; expected a regular "
                    "file (remove it)") from None
            try:
                st = os.fstat(fd)
                if not stat.S_ISREG(st.st_mode) or st.st_nlink > 1:
                    # a hard link would have the lock's record written into another file
                    raise UnsafeArtefactError(f"lock file {lock_path} is not a regular file of its own "
                                              f"({st.st_nlink} links); remove it")
                fcntl.flock(fd, fcntl.LOCK_EX)
                held = os.fstat(fd)
                try:
                    now = os.stat(lock_path, follow_symlinks=False)
                except FileNotFoundError:
                    now = None
                if now is not None and (now.st_ino, now.st_dev) == (held.st_ino, held.st_dev):
                    break
            except BaseException:
                os.close(fd)
                raise
            os.close(fd)  # the holder before us removed it on release: lock the new file
        try:
            left = os.pread(fd, 4096, 0)
            if left.strip():
                self.log(f"[lock] {lock_path.name}: taking over a lock left by a process that died "
                         f"({holder_words(left)}); it no longer holds it")
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                      "since": time.strftime("%Y-%m-%dT%H:%M:%S")}).encode(), 0)
            yield
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(lock_path)  # before unlocking: a waiter then finds the path gone and retries
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def path_for(self, stage: str, key: Mapping[str, Any]) -> Path:
        """Directory of the artefact of ``stage`` with settings ``key``."""
        return artefact_paths(self.root, stage, key).final

    def run(self, stage: str, key: Mapping[str, Any],
            fn: Callable[[Path, Path], Mapping[str, Any] | None]) -> Artefact:
        """Returns the artefact of ``stage``, computing it with ``fn`` unless it exists.

        Args:
            stage: stage name (a file-name-safe string).
            key: every setting the artefact depends on, including upstream artefact hashes.
            fn: ``fn(out_dir, work_dir) -> meta`` writes the artefact's files into ``out_dir``
                (a fresh temporary directory) and may keep resumable checkpoints in
                ``work_dir`` (kept across interrupted runs, deleted on success). The returned
                mapping (JSON-able) is stored in ``meta.json``.

        Returns:
            The finished :class:`Artefact`.
        """
        paths = artefact_paths(self.root, stage, key)
        key_hash, final, tmp, work, aside = paths.key_hash, paths.final, paths.tmp, paths.work, paths.corrupt
        with self._lock(final.name):
            meta_path = final / "meta.json"
            for entry in (tmp, work, aside):
                if entry.is_symlink():
                    raise UnsafeArtefactError(f"{entry} is a symbolic link (to {os.readlink(entry)!r}); expected a "
                                              "directory of this store (remove it)")
            if final.is_symlink() or meta_path.is_symlink():
                check_artefact_safe(final)  # refused: a link is never followed
            if meta_path.exists():
                meta, problem = verify_artefact(final)
                if problem == LEGACY:
                    # written before integrity records existed: record the files as they are now,
                    # so damage from here on is detected (it cannot be checked retroactively)
                    self.log(f"[warn] {stage} ({final.name}): {LEGACY}; recording its file checksums now")
                    meta.update(files=_file_records(final))
                    meta["meta_sha256"] = _meta_checksum(meta)
                    _write_json_atomic(meta_path, meta)
                    problem = None
                if problem is None:
                    self.log(f"[skip] {stage} ({final.name}): artefact exists")
                    # the log keeps the cost of the run that computed it
                    self._record(stage, key_hash, final, skipped=True, wall_s=float(meta.get("wall_s", 0.0)),
                                 peak_rss_mb=meta.get("peak_rss_mb"), meta=meta)
                    return Artefact(stage, final, key_hash, meta, skipped=True)
                self.log(f"[corrupt] {stage} ({final.name}): {problem}; moved to {aside.name}, recomputing")
                if aside.exists():
                    shutil.rmtree(aside)
                os.replace(final, aside)
                self.corruptions.append({"stage": stage, "artefact": final.name, "problem": problem})
            if tmp.exists():
                shutil.rmtree(tmp)
            tmp.mkdir(parents=True)
            work.mkdir(exist_ok=True)
            earlier = self._earlier_attempts(stage, work)
            uncounted = max(0, logged_attempts(self.root, final.name) - len(earlier))
            self.log(f"[run ] {stage} ({final.name})" + (
                f": attempt {len(earlier) + uncounted + 1}" if earlier or uncounted else ""))
            self._stage_log("run", final.name)
            record = work / f"{ATTEMPT_PREFIX}{os.getpid()}-{time.time_ns()}.json"

            def beat(wall_s: float, cpu_s: float, peak_rss_mb: float) -> None:
                _write_json_atomic(record, {"pid": os.getpid(), "wall_s": wall_s, "cpu_s": cpu_s,
                                            "peak_rss_mb": peak_rss_mb})

            try:
                with StageTimer(heartbeat=beat, heartbeat_every=self.heartbeat_every) as timer:
                    meta = dict(fn(tmp, work) or {})
                if timer.heartbeat_error is not None:
                    self.log(f"[warn] {stage} ({final.name}): its cost record {record} could not be written "
                             f"({timer.heartbeat_error}); had it been killed, its cost would have been lost")
                meta.update(
                    key=_canonical(key),
                    wall_s=timer.wall_s + math.fsum(a["wall_s"] for a in earlier),
                    cpu_s=timer.cpu_s + math.fsum(a["cpu_s"] for a in earlier),
                    peak_rss_mb=max([timer.peak_rss_mb, *(a["peak_rss_mb"] for a in earlier)]),
                    attempts=len(earlier) + 1,
                    finished=time.strftime("%Y-%m-%dT%H:%M:%S"), files=_file_records(tmp),
                )
                if earlier:
                    meta.update(attempt_wall_s=timer.wall_s, attempt_cpu_s=timer.cpu_s)
                if uncounted:
                    meta.update(uncounted_attempts=uncounted)
                meta["meta_sha256"] = _meta_checksum(meta)
                _write_json_atomic(tmp / "meta.json", meta)
                if final.exists():  # a stale directory without meta.json
                    shutil.rmtree(final)
                os.replace(tmp, final)
            except OSError as err:
                if err.errno not in STORAGE_ERRNOS:
                    raise
                raise _storage_error(err, stage, tmp) from err
            shutil.rmtree(work, ignore_errors=True)
            self._stage_log("done", final.name)
            over = f" over {meta['attempts']} attempts" if earlier else ""
            if uncounted:
                over += f" (and {uncounted} earlier attempt(s) that left no cost record: a lower bound)"
            self.log(f"[done] {stage}: {meta['wall_s']:.1f} s{over}, peak RSS {meta['peak_rss_mb']:.0f} MB")
            self._record(stage, key_hash, final, skipped=False, wall_s=meta["wall_s"],
                         peak_rss_mb=meta["peak_rss_mb"], meta=meta)
            return Artefact(stage, final, key_hash, meta, skipped=False)

    def _earlier_attempts(self, stage: str, work: Path) -> list[dict[str, float]]:
        """The cost records that earlier attempts at a stage left in its ``work`` directory
        (:func:`attempt_records`); one that is unreadable is reported and left out (the stage log
        still counts its attempt, which then makes the cost a lower bound)."""
        def report(path: Path, err: Exception) -> None:
            self.log(f"[warn] {stage}: the cost record {path.name} of an earlier attempt is unreadable "
                     f"({err}); its cost is not counted")

        return attempt_records(work, report)

    def _stage_log(self, event: str, artefact: str) -> None:
        """Appends ``{"event": "run" | "done", "artefact", "pid", "host", "time"}`` to :data:`STAGE_LOG` in
        ``root`` (one ``O_APPEND`` write per line, under the artefact's lock): which process started and
        finished which artefact, across runs and processes sharing ``root``."""
        line = json.dumps({"event": event, "artefact": artefact, "pid": os.getpid(), "host": socket.gethostname(),
                           "time": time.time()}) + "\n"
        path = self.root / STAGE_LOG
        flags = os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
        try:
            fd = os.open(path, flags, 0o644)  # O_NONBLOCK: a FIFO planted there fails instead of blocking
        except OSError as err:
            raise UnsafeArtefactError(f"stage log {path} cannot be opened ({err.strerror}); expected a regular file "
                                      "(remove it)") from None
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode) or st.st_nlink > 1:
                raise UnsafeArtefactError(f"stage log {path} is not a regular file of its own ({st.st_nlink} links); "
                                          "remove it")
            os.write(fd, line.encode())
        finally:
            os.close(fd)

    def _record(self, stage: str, key_hash: str, path: Path, *, skipped: bool, wall_s: float,
                peak_rss_mb: float | None, meta: Mapping[str, Any]) -> None:
        entry = {
            "stage": stage, "artefact": path.name, "skipped": skipped, "wall_s": wall_s,
            "peak_rss_mb": peak_rss_mb, "queries": int(meta.get("queries", 0)),
        }
        for extra in ("updates", "update_s", "cpu_s", "attempts", "uncounted_attempts"):
            if extra in meta:
                entry[extra] = meta[extra]
        self.entries.append(entry)
        if self.timing_log is not None:
            _write_json_atomic(self.timing_log, {"stages": self.entries})


def logged_attempts(root: Path | str, artefact: str) -> int:
    """How many times :data:`STAGE_LOG` in ``root`` shows ``artefact`` started since it last finished.

    Called before a stage starts, it counts the earlier attempts at it; for a finished artefact
    whose stage log ends with ``done``, use :func:`attempts_of_last_computation`. Lines that do not
    parse (none are written so) are not counted.
    """
    return _count_runs(Path(root), artefact)[0]


def attempts_of_last_computation(root: Path | str, artefact: str) -> int | None:
    """How many ``run`` events of ``artefact`` led to its last ``done`` in ``root``'s stage log (None: never done)."""
    return _count_runs(Path(root), artefact)[1]


def _count_runs(root: Path, artefact: str) -> tuple[int, int | None]:
    path = root / STAGE_LOG
    if path.is_symlink() or not path.is_file():
        return 0, None
    runs, last = 0, None
    for line in path.read_text(errors="replace").splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if not isinstance(rec, dict) or rec.get("artefact") != artefact:
            continue
        if rec.get("event") == "run":
            runs += 1
        elif rec.get("event") == "done":
            runs, last = 0, runs
    return runs, last


def attempt_records(work: Path | str, on_unreadable: Callable[[Path, Exception], None] | None = None,
                    ) -> list[dict[str, float]]:
    """The cost records (``wall_s``, ``cpu_s``, ``peak_rss_mb``) the attempts at a stage left in its
    ``<dir>.work`` (a running attempt's is at most one heartbeat old), in name order.

    Args:
        work: the stage's work directory.
        on_unreadable: called with the path and the error of a record that is a link, unreadable
            or malformed, which is left out; None: left out without a call.
    """
    out = []
    for path in sorted(Path(work).glob(f"{ATTEMPT_PREFIX}*.json")):
        try:
            if path.is_symlink():
                raise ValueError("a symbolic link")
            rec = json.loads(path.read_text())
            out.append({k: float(rec[k]) for k in ("wall_s", "cpu_s")} | {
                "peak_rss_mb": float(rec.get("peak_rss_mb") or 0.0)})
        except (OSError, ValueError, KeyError, TypeError) as err:
            if on_unreadable is not None:
                on_unreadable(path, err)
    return out


def lock_file(root: Path | str, artefact: str) -> Path:
    """The lock file a store holds while it computes ``artefact`` (``<stage>-<hash>``): ``<root>/.<artefact>.lock``."""
    return Path(root) / f".{artefact}.lock"


def lock_holder(record: bytes) -> tuple[int, str, str] | None:
    """The ``(pid, host, since)`` a lock file's record names; None for an empty or unreadable record
    (a lock being written or released)."""
    try:
        rec = json.loads(record.decode())
        return int(rec["pid"]), str(rec["host"]), str(rec["since"])
    except (ValueError, KeyError, TypeError, AttributeError):
        return None


def holder_words(record: bytes) -> str:
    """The holder a lock file records, in words."""
    holder = lock_holder(record)
    if holder is None:
        return f"an unreadable record {record[:60]!r}"
    pid, host, since = holder
    return f"pid {pid} on host {host!r} since {since}"


def check_artefact_root(root: Path | str) -> Path:
    """Makes sure ``root`` is (or can be made) a directory this process can write in; before any work.

    ``os.access`` answers for the process's permissions; a probe file is then created and removed,
    which also fails where ``os.access`` cannot tell (a read-only file system, root on a read-only
    mount).

    Args:
        root: the artefact directory (created when missing).

    Returns:
        ``root`` as a ``Path``.

    Raises:
        ValueError: ``root`` (or a parent) is not a directory, or it is not writable; the message
            names it.
    """
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise ValueError(f"artefact_dir={str(root)!r} is not a directory; expected a writable directory")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"artefact_dir={str(root)!r} cannot be created ({err.strerror}: {err.filename}); "
                         "expected a writable directory") from None
    if not os.access(root, os.W_OK | os.X_OK):
        why = "a read-only file system" if os.statvfs(root).f_flag & os.ST_RDONLY else "no write permission"
        raise ValueError(f"artefact_dir={str(root)!r} is not writable ({why}); expected a writable directory")
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=root)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise ValueError(f"artefact_dir={str(root)!r} is not writable ({err.strerror}); expected a writable "
                         "directory") from None
    return root


def _storage_error(err: OSError, stage: str, where: Path) -> OSError:
    """``err`` (a full / failing disk) as an ``OSError`` of the same errno that names the file."""
    path = err.filename or where
    return OSError(err.errno, f"{err.strerror or err} [stage {stage!r}: its partial output in {where.name} is never "
                   "reused; the next run recomputes it]", str(path))


def check_artefact_safe(path: Path | str) -> None:
    """Refuses an artefact directory that is or holds a symbolic link or a special file.

    Only ``lstat`` is used: nothing is read, and no link is followed.

    Raises:
        UnsafeArtefactError: naming the first such entry.
    """
    path = Path(path)
    if path.is_symlink():
        raise UnsafeArtefactError(f"artefact {path} is a symbolic link (to {os.readlink(path)!r}); expected a "
                                  "directory (remove it)")
    if not path.is_dir():
        raise UnsafeArtefactError(f"artefact {path} is not a directory; remove it")
    for dirpath, dirnames, filenames in os.walk(path, followlinks=False):
        for name in sorted(dirnames + filenames):
            entry = Path(dirpath) / name
            mode = entry.lstat().st_mode
            if stat.S_ISLNK(mode):
                raise UnsafeArtefactError(
                    f"artefact {path.name} holds a symbolic link {entry.relative_to(path)} (to {os.readlink(entry)!r}); "
                    "an artefact holds regular files only (remove it)")
            if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
                raise UnsafeArtefactError(
                    f"artefact {path.name} holds {entry.relative_to(path)}, which is not a regular file; "
                    "an artefact holds regular files only (remove it)")


def _check_names_and_hash(path: Path, meta: Mapping[str, Any]) -> None:
    """Refuses a meta.json that records a file outside its artefact, or whose key does not hash to its name."""
    files = meta.get("files", {})
    if not isinstance(files, Mapping):
        raise UnsafeArtefactError(f"{path / 'meta.json'} records files as a {type(files).__name__}; expected an object")
    for name in files:
        rel = Path(str(name))
        if rel.is_absolute() or ".." in rel.parts or str(name) in ("", "."):
            raise UnsafeArtefactError(f"{path / 'meta.json'} records the file {str(name)!r}, which is outside its "
                                      "artefact; expected paths relative to it (remove the artefact)")
    stage, sep, digest = path.name.rpartition("-")
    if not sep or "key" not in meta:
        raise UnsafeArtefactError(f"{path / 'meta.json'} has no key to check the directory name {path.name!r} "
                                  "against; expected <stage>-<hash of its key> (remove the artefact)")
    try:
        want = config_hash(meta["key"])
    except (ValueError, TypeError):
        want = None
    if want != digest:
        raise UnsafeArtefactError(f"{path / 'meta.json'} holds a key whose hash is {want}, but its directory is "
                                  f"named {path.name!r}; expected {stage}-{want} (remove the artefact)")


#: ``verify_artefact``'s problem for an artefact written before integrity records existed.
LEGACY = "meta.json has no integrity records (written by an older version)"


def _file_records(directory: Path) -> dict[str, dict[str, Any]]:
    """Relative path -> ``{"size", "sha256"}`` of every file under ``directory`` but meta.json."""
    return {
        str(p.relative_to(directory)): file_digest(p)
        for p in sorted(directory.rglob("*"))
        if p.is_file() and p.relative_to(directory) != Path("meta.json")
    }


def _meta_checksum(meta: Mapping[str, Any]) -> str:
    body = {k: v for k, v in meta.items() if k != "meta_sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def verify_artefact(path: Path | str) -> tuple[dict[str, Any], str | None]:
    """Checks a finished artefact directory against the records of its ``meta.json``.

    Args:
        path: the artefact directory.

    Returns:
        ``(meta, problem)``: ``problem`` is None when meta.json matches its checksum and every
        recorded file is present with its size and sha256, and no other file is there;
        otherwise a sentence naming the first damaged file. An artefact written before
        integrity records existed (no ``files`` entry) gives ``problem ==`` :data:`LEGACY`.

    Raises:
        UnsafeArtefactError: the directory is or holds a symbolic link or a special file, its
            meta.json records a file outside it, or its name is not ``<stage>-<hash of its key>``
            (checked before any recorded file is read).
    """
    path = Path(path)
    check_artefact_safe(path)
    meta_path = path / "meta.json"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as err:
        return {}, f"meta.json is unreadable ({type(err).__name__}: {err})"
    if not isinstance(meta, dict):
        return {}, f"meta.json holds a {type(meta).__name__}, expected an object"
    _check_names_and_hash(path, meta)
    if "files" not in meta or "meta_sha256" not in meta:
        return meta, LEGACY
    if meta["meta_sha256"] != _meta_checksum(meta):
        return meta, "meta.json does not match its checksum meta_sha256 (altered)"
    records = meta["files"]
    present = {str(p.relative_to(path)) for p in path.rglob("*") if p.is_file()} - {"meta.json"}
    for name, want in sorted(records.items()):
        file = path / name
        if name not in present:
            return meta, f"{name} is missing"
        size = file.stat().st_size
        if size != want["size"]:
            return meta, f"{name} has {size} bytes, meta.json records {want['size']} (truncated or altered)"
        got = file_digest(file)["sha256"]
        if got != want["sha256"]:
            return meta, f"{name} has sha256 {got[:16]}..., meta.json records {want['sha256'][:16]}... (altered)"
    extra = sorted(present - set(records))
    if extra:
        return meta, f"unexpected file(s) {extra} not recorded in meta.json"
    return meta, None


def _write_json_atomic(path: Path, obj: Any) -> None:
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True))
    os.replace(tmp, path)
