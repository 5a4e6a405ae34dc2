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
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchrl_dr.checkpointing import file_digest
from torchrl_dr.pipeline.timing import StageTimer

__all__ = ["Artefact", "ArtefactStore", "config_hash", "verify_artefact"]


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


class ArtefactStore:
    """Runs stages into content-addressed directories and logs their cost.

    Args:
        root: directory holding the artefact directories.
        timing_log: JSON file (in the run directory) that receives one entry per stage:
            wall time, peak RSS, whether it was skipped (a skipped stage reports the wall time
            and peak RSS of the run that computed it).
        log: callable used for one-line progress messages.
    """

    def __init__(self, root: Path | str, timing_log: Path | str | None = None,
                 log: Callable[[str], None] = print) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.timing_log = Path(timing_log) if timing_log is not None else None
        self.log = log
        self.entries: list[dict[str, Any]] = []
        #: artefacts found damaged (and recomputed) by this store: stage, artefact, problem
        self.corruptions: list[dict[str, Any]] = []

    @contextlib.contextmanager
    def _lock(self, name: str) -> Iterator[None]:
        lock_path = self.root / f".{name}.lock"
        with open(lock_path, "w") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    def path_for(self, stage: str, key: Mapping[str, Any]) -> Path:
        """Directory of the artefact of ``stage`` with settings ``key``."""
        return self.root / f"{stage}-{config_hash(key)}"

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
        if not stage.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"stage name must be alphanumeric with - or _, got {stage!r}")
        key_hash = config_hash(key)
        final = self.root / f"{stage}-{key_hash}"
        with self._lock(final.name):
            meta_path = final / "meta.json"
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
                aside = final.with_name(final.name + ".corrupt")
                self.log(f"[corrupt] {stage} ({final.name}): {problem}; moved to {aside.name}, recomputing")
                if aside.exists():
                    shutil.rmtree(aside)
                os.replace(final, aside)
                self.corruptions.append({"stage": stage, "artefact": final.name, "problem": problem})
            tmp = final.with_name(final.name + ".tmp")
            work = final.with_name(final.name + ".work")
            if tmp.exists():
                shutil.rmtree(tmp)
            tmp.mkdir(parents=True)
            work.mkdir(exist_ok=True)
            self.log(f"[run ] {stage} ({final.name})")
            with StageTimer() as timer:
                meta = dict(fn(tmp, work) or {})
            meta.update(
                key=_canonical(key), wall_s=timer.wall_s, cpu_s=timer.cpu_s, peak_rss_mb=timer.peak_rss_mb,
                finished=time.strftime("%Y-%m-%dT%H:%M:%S"), files=_file_records(tmp),
            )
            meta["meta_sha256"] = _meta_checksum(meta)
            _write_json_atomic(tmp / "meta.json", meta)
            if final.exists():  # a stale directory without meta.json
                shutil.rmtree(final)
            os.replace(tmp, final)
            shutil.rmtree(work, ignore_errors=True)
            self.log(f"[done] {stage}: {timer.wall_s:.1f} s, peak RSS {timer.peak_rss_mb:.0f} MB")
            self._record(stage, key_hash, final, skipped=False, wall_s=timer.wall_s,
                         peak_rss_mb=timer.peak_rss_mb, meta=meta)
            return Artefact(stage, final, key_hash, meta, skipped=False)

    def _record(self, stage: str, key_hash: str, path: Path, *, skipped: bool, wall_s: float,
                peak_rss_mb: float | None, meta: Mapping[str, Any]) -> None:
        entry = {
            "stage": stage, "artefact": path.name, "skipped": skipped, "wall_s": wall_s,
            "peak_rss_mb": peak_rss_mb, "queries": int(meta.get("queries", 0)),
        }
        for extra in ("updates", "update_s", "cpu_s"):
            if extra in meta:
                entry[extra] = meta[extra]
        self.entries.append(entry)
        if self.timing_log is not None:
            _write_json_atomic(self.timing_log, {"stages": self.entries})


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
    """
    path = Path(path)
    meta_path = path / "meta.json"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as err:
        return {}, f"meta.json is unreadable ({type(err).__name__}: {err})"
    if not isinstance(meta, dict):
        return {}, f"meta.json holds a {type(meta).__name__}, expected an object"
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
