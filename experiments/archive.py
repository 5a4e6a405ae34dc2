"""One deterministic archive per env of the raw per-seed run files: ``results/archive/<env>.tar.xz``.

The archive holds what ``results/<env>/`` no longer tracks file by file: per seed the run's own
``results.csv``, ``report.md``, resolved ``config.yaml``, hydra's config and overrides and
``timings.json``, the runs merged beside them (``<env>/seed_<k>/<run name>/``), and the
superseded or side runs of that env (the first reduced-budget runs, the ablation CSVs). Paths inside
are relative to ``results/``, so ``tar -xJf results/archive/<env>.tar.xz -C results`` restores
the former layout. PNG plots are not archived: ``python -m torchrl_dr.eval.report <csv>``
rebuilds them from the archived CSV.

Deterministic: entries sorted by name, mtime 0, uid / gid 0, no owner names, mode 0644, xz
preset 9, so the same files give the same bytes (and a merge that adds nothing new leaves the
archive unchanged).

Usage: ``python experiments/archive.py list <env>`` or ``python experiments/archive.py extract <env> <dir>``.
"""

from __future__ import annotations

import io
import lzma
import sys
import tarfile
from pathlib import Path

ARCHIVE_DIR = Path("results") / "archive"


def archive_path(env: str, root: Path = Path(".")) -> Path:
    return root / ARCHIVE_DIR / f"{env}.tar.xz"


def read(path: Path) -> dict[str, bytes]:
    """The members of an archive as ``{name: bytes}`` ({} when it does not exist)."""
    if not path.exists():
        return {}
    with tarfile.open(path, "r:xz") as tar:
        return {m.name: tar.extractfile(m).read() for m in tar.getmembers() if m.isfile()}


def write(path: Path, files: dict[str, bytes]) -> None:
    """Writes ``files`` as a deterministic tar.xz (sorted, mtime 0, root-owned, 0644)."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for name in sorted(files):
            data = files[name]
            info = tarfile.TarInfo(name)
            info.size, info.mtime, info.mode = len(data), 0, 0o644
            info.uid = info.gid = 0
            info.uname = info.gname = ""
            tar.addfile(info, io.BytesIO(data))
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = lzma.compress(buf.getvalue(), format=lzma.FORMAT_XZ, check=lzma.CHECK_CRC64, preset=9)
    if not path.exists() or path.read_bytes() != blob:
        path.write_bytes(blob)


def add(env: str, files: dict[str, bytes], root: Path = Path(".")) -> Path:
    """Adds (or replaces) ``files`` in ``results/archive/<env>.tar.xz``; returns its path."""
    path = archive_path(env, root)
    members = read(path)
    members.update(files)
    write(path, members)
    return path


def main(argv: list[str]) -> None:
    if len(argv) < 2 or argv[0] not in ("list", "extract") or (argv[0] == "extract" and len(argv) != 3):
        raise SystemExit(__doc__)
    path = archive_path(argv[1])
    if not path.exists():
        raise SystemExit(f"{path} does not exist")
    members = read(path)
    if argv[0] == "list":
        for name in sorted(members):
            print(f"{len(members[name]):>9}  {name}")
        return
    out = Path(argv[2])
    for name, data in members.items():
        dest = (out / name).resolve()
        if out.resolve() not in dest.parents:
            raise SystemExit(f"{path}: member {name!r} leaves {out}")
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_bytes(data)
    print(f"extracted {len(members)} files into {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
