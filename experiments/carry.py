"""Carries a run's small stage artefacts and resumable checkpoints to the next machine, through a commit.

A run may outlive the machine it started on: when the work runs on fresh machines, one after
another, and only commits survive each of them, a run that needs several machines in a row (the
``reacher_paper`` preset: two SAC stages of about 2 h each, then hours of offline fits) must
commit what each machine finished, and the next machine must put it back where the pipeline
looks for it.

``save`` packs, from one artefact directory, every finished artefact (``<stage>-<hash>/`` whose
``meta.json`` verifies) and every resumable checkpoint directory (``<stage>-<hash>.work/``) whose
files are each at most ``--max-file-mb``, into one deterministic ``tar.xz`` (the format of
``experiments/archive.py``). A directory holding a larger file is left out whole and listed. Those
are the stages that the next run recomputes from what is carried, with the same key and seed:
the MVR model (its 2000-point factors are 245 MB, rebuilt in 18 s) and the datasets (10^6
transitions, minutes). Interrupted outputs (``.tmp``) and lock files are never carried.

A running SAC stage's checkpoint holds its replay buffer's whole storage (91 MB for Reacher's 10^6
rows, however few are filled). ``save`` carries it compact instead
(:func:`torchrl_dr.trainers.sac_replay_log.compact_sac_checkpoint`): the buffer kept as the actions
taken, 8 bytes per Reacher step, which the resumed run replays on the stage's env to rebuild the
buffer, checked against the recorded digest (about 1800 steps/s on the learned Reacher env, 9 min
for 10^6 steps). A compact checkpoint still above ``--max-file-mb`` is left out, and so is one
whose buffer evicted transitions (``buffer_size`` below the steps taken).

``restore`` puts the members back into an artefact directory. It refuses a member that would
leave the directory, leaves alone every artefact or checkpoint directory that is already there
(the local one may be newer), and verifies every restored artefact against its ``meta.json``.

Usage:
    python experiments/carry.py save <artefact_dir> <archive.tar.xz> [--max-file-mb 20]
    python experiments/carry.py restore <archive.tar.xz> <artefact_dir>
    python experiments/carry.py list <archive.tar.xz>
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import archive  # noqa: E402  (experiments/archive.py: the deterministic tar.xz)

from torchrl_dr.pipeline.artefacts import verify_artefact  # noqa: E402
from torchrl_dr.trainers.sac_replay_log import compact_sac_checkpoint  # noqa: E402

DEFAULT_MAX_FILE_MB = 20.0
SAC_CHECKPOINT = "sac_checkpoint.pt"


def _largest_file(path: Path) -> tuple[Path | None, int]:
    """The largest file under ``path`` and its size in bytes (``(None, 0)`` when it holds none)."""
    best, size = None, 0
    for f in path.rglob("*"):
        if f.is_file() and f.stat().st_size > size:
            best, size = f, f.stat().st_size
    return best, size


def select(artefact_dir: Path, max_file_mb: float) -> tuple[list[Path], list[str]]:
    """The directories of ``artefact_dir`` that ``save`` carries, and why each other one is left out.

    Args:
        artefact_dir: a pipeline artefact directory (``outputs/<run>/seed_<k>/artefacts``).
        max_file_mb: the largest file a carried directory may hold, in MB (10^6 bytes).

    Returns:
        ``(carried, left_out)``: the carried directories, sorted by name, and one line per
        directory left out. A checkpoint directory whose only file above the limit is a SAC
        checkpoint is among the carried ones: :func:`save` carries that checkpoint compact, or
        leaves the directory out when even the compact form is above the limit.

    Raises:
        ValueError: ``artefact_dir`` is not a directory, or ``max_file_mb`` is not positive.
    """
    if not artefact_dir.is_dir():
        raise ValueError(f"artefact directory {artefact_dir} does not exist or is not a directory")
    if not max_file_mb > 0:
        raise ValueError(f"--max-file-mb must be > 0, got {max_file_mb}")
    carried, left_out = [], []
    for d in sorted(p for p in artefact_dir.iterdir() if p.is_dir()):
        if d.name.endswith(".work"):
            kind = "checkpoint"
        elif d.name.endswith((".tmp", ".corrupt")):
            left_out.append(f"{d.name}: interrupted or damaged output, never carried")
            continue
        else:
            kind = "artefact"
            if not (d / "meta.json").exists():
                left_out.append(f"{d.name}: no meta.json, not a finished artefact")
                continue
            _, problem = verify_artefact(d)
            if problem is not None:
                left_out.append(f"{d.name}: does not verify ({problem})")
                continue
        big, size = _largest_file(d)
        if big is None:
            left_out.append(f"{d.name}: empty {kind} directory")
        elif size > max_file_mb * 1e6 and kind == "checkpoint" and big == d / SAC_CHECKPOINT:
            carried.append(d)  # carried compact (save checks the compact size)
        elif size > max_file_mb * 1e6:
            then = "restarts that stage" if kind == "checkpoint" else "recomputes it"
            left_out.append(f"{d.name}: {big.relative_to(d)} is {size / 1e6:.3g} MB > {max_file_mb:g} MB "
                            f"(the next run {then})")
        else:
            carried.append(d)
    return carried, left_out


def save(artefact_dir: Path, out: Path,
         max_file_mb: float = DEFAULT_MAX_FILE_MB) -> tuple[list[str], list[str], list[str]]:
    """Writes the directories :func:`select` carries into the deterministic ``tar.xz`` ``out``.

    Returns:
        ``(carried names, left-out lines, compacted lines)``: a compacted line names a checkpoint
        directory whose SAC checkpoint was carried compact, with both sizes.
    """
    carried, left_out = select(artefact_dir, max_file_mb)
    files, names, compacted = {}, [], []
    for d in carried:
        dir_files = {str(f.relative_to(artefact_dir)): f.read_bytes() for f in sorted(d.rglob("*")) if f.is_file()}
        sac = d / SAC_CHECKPOINT
        if sac.is_file() and sac.stat().st_size > max_file_mb * 1e6:
            compact = _compact_files(sac, max_file_mb)
            if isinstance(compact, str):
                left_out.append(f"{d.name}: {compact} (the next run restarts that stage)")
                continue
            for rel, data in compact.items():
                dir_files[str((sac.parent / rel).relative_to(artefact_dir))] = data
            compacted.append(f"{d.name}: {SAC_CHECKPOINT} {sac.stat().st_size / 1e6:.3g} MB carried as "
                             f"{len(compact[SAC_CHECKPOINT]) / 1e6:.3g} MB (the buffer as its actions)")
        names.append(d.name)
        files.update(dir_files)
    archive.write(out, files)
    return names, left_out, compacted


def _compact_files(sac: Path, max_file_mb: float) -> dict[str, bytes] | str:
    """The compact form of the SAC checkpoint ``sac`` and its sha256 record (names relative to its
    directory), or why it cannot be carried."""
    with tempfile.TemporaryDirectory() as tmp:
        dst = Path(tmp) / SAC_CHECKPOINT
        try:
            made = compact_sac_checkpoint(sac, dst)
        except ValueError as err:
            return f"cannot be compacted ({err})"
        if made["bytes"] > max_file_mb * 1e6:
            return (f"{SAC_CHECKPOINT} is {made['bytes'] / 1e6:.3g} MB > {max_file_mb:g} MB even compact "
                    f"({made['transitions']} transitions)")
        return {f.name: f.read_bytes() for f in sorted(Path(tmp).iterdir()) if f.is_file()}


def restore(src: Path, artefact_dir: Path) -> tuple[list[str], list[str]]:
    """Extracts the carried directories of ``src`` into ``artefact_dir``.

    Returns:
        ``(restored directory names, skipped lines)``: a directory already present is skipped.

    Raises:
        ValueError: ``src`` does not exist, a member would leave ``artefact_dir``, or a restored
            artefact does not verify against its ``meta.json`` (it is removed again first).
    """
    if not src.is_file():
        raise ValueError(f"carry archive {src} does not exist")
    members = archive.read(src)
    root = artefact_dir.resolve()
    by_dir: dict[str, dict[str, bytes]] = {}
    for name, data in members.items():
        dest = (root / name).resolve()
        if root not in dest.parents or dest.parent == root:
            raise ValueError(f"{src}: member {name!r} is not inside a directory of {artefact_dir}")
        by_dir.setdefault(dest.relative_to(root).parts[0], {})[name] = data
    restored, skipped = [], []
    for top, files in sorted(by_dir.items()):
        if (root / top).exists():
            skipped.append(f"{top}: already in {artefact_dir}, left as it is")
            continue
        for name, data in files.items():
            dest = root / name
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(data)
        if not top.endswith(".work"):
            _, problem = verify_artefact(root / top)
            if problem is not None:
                shutil.rmtree(root / top)
                raise ValueError(f"{src}: restored artefact {top} does not verify ({problem}); removed it")
        restored.append(top)
    return restored, skipped


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_save = sub.add_parser("save", help="pack the small finished artefacts and checkpoints of an artefact dir")
    p_save.add_argument("artefact_dir", type=Path)
    p_save.add_argument("archive", type=Path)
    p_save.add_argument("--max-file-mb", type=float, default=DEFAULT_MAX_FILE_MB)
    p_restore = sub.add_parser("restore", help="put a carry archive's directories back into an artefact dir")
    p_restore.add_argument("archive", type=Path)
    p_restore.add_argument("artefact_dir", type=Path)
    p_list = sub.add_parser("list", help="the members of a carry archive")
    p_list.add_argument("archive", type=Path)
    args = parser.parse_args(argv)
    try:
        if args.command == "save":
            names, left_out, compacted = save(args.artefact_dir, args.archive, args.max_file_mb)
            print(f"{args.archive}: carries {len(names)} directories: {', '.join(names) or '-'}")
            for line in compacted:
                print(f"  compact {line}")
            for line in left_out:
                print(f"  left out {line}")
        elif args.command == "restore":
            args.artefact_dir.mkdir(parents=True, exist_ok=True)
            names, skipped = restore(args.archive, args.artefact_dir)
            print(f"{args.artefact_dir}: restored {len(names)} directories: {', '.join(names) or '-'}")
            for line in skipped:
                print(f"  skipped {line}")
        else:
            if not args.archive.is_file():
                raise ValueError(f"carry archive {args.archive} does not exist")
            for name, data in sorted(archive.read(args.archive).items()):
                print(f"{len(data):>10}  {name}")
    except ValueError as err:
        raise SystemExit(f"carry.py {args.command}: {err}") from None


if __name__ == "__main__":
    main(sys.argv[1:])
