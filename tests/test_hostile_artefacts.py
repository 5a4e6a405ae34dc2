"""A hostile shared artefact directory: each planted entry is refused naming the file; nothing outside is touched.

Other users of a shared ``artefact_dir`` may plant: a symbolic link inside an artefact (to a file
or a directory outside), an artefact directory that is itself a link, a link in place of the
``meta.json``, a ``.tmp`` / ``.work`` / ``.corrupt`` entry or a lock file; a special file (a FIFO,
whose read would block); a ``meta.json`` (with a matching checksum) recording files outside its
artefact (``../``, absolute paths); an artefact copied under the name of another key; a tensor
file of the wrong shape or dtype for the stage that loads it. Each is refused with an error that
names the file. A Python audit hook records every file opened, renamed, removed or created while
the store runs: none lies outside the artefact directory. A lock file left by a process that died
is taken over (reported), not honoured forever; a live holder's lock is honoured.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torchrl_dr.checkpointing import check_state_dict, save_atomic
from torchrl_dr.pipeline import artefacts
from torchrl_dr.pipeline.artefacts import ArtefactStore, UnsafeArtefactError, config_hash

#: paths touched while ``_Watch`` is on: (audit event, path)
_TOUCHED: list[tuple[str, str]] = []
_WATCHING = [False]
_EVENTS = {"open": 1, "os.rename": 2, "os.remove": 1, "os.rmdir": 1, "os.mkdir": 1, "os.symlink": 2,
           "shutil.rmtree": 1, "os.truncate": 1, "os.listdir": 1, "os.scandir": 1}


def _audit(event: str, args: tuple) -> None:
    if _WATCHING[0] and event in _EVENTS:
        # an open that does not follow a final link touches the link itself, not what it names
        nofollow = event == "open" and len(args) > 2 and isinstance(args[2], int) and args[2] & os.O_NOFOLLOW
        for a in args[: _EVENTS[event]]:
            if isinstance(a, (str, bytes, os.PathLike)):
                _TOUCHED.append(("open-nofollow" if nofollow else event, os.fsdecode(a)))


sys.addaudithook(_audit)


class _Watch:
    """Records the paths the code under it opens, renames, removes or creates."""

    def __enter__(self):
        _TOUCHED.clear()
        _WATCHING[0] = True
        return self

    def __exit__(self, *exc):
        _WATCHING[0] = False

    @staticmethod
    def outside(root: Path) -> list[tuple[str, str]]:
        """Touched paths outside ``root`` (the Python installation's own files aside)."""
        root = Path(os.path.realpath(root))
        out = []
        for event, p in _TOUCHED:
            if not os.path.isabs(p):
                continue
            real = Path(os.path.realpath(os.path.dirname(p))) / os.path.basename(p) if event == "open-nofollow" \
                else Path(os.path.realpath(p))
            if real == root or root in real.parents:
                continue
            if real.parts[:2] in (("/", "usr"), ("/", "proc"), ("/", "dev")) or sys.prefix in str(real) or \
                    sys.base_prefix in str(real) or "site-packages" in str(real):
                continue
            out.append((event, p))
        return out


def stage(out: Path, work: Path) -> dict:
    save_atomic({"w": torch.arange(8.0)}, out / "model.pt")
    (out / "storage").mkdir()
    (out / "storage" / "x.memmap").write_bytes(b"\0" * 64)
    return {"queries": 1}


KEY = {"budget": 3}


@pytest.fixture
def shared(tmp_path):
    """A shared store with one finished artefact, and a secret file outside it."""
    root = tmp_path / "shared"
    store = ArtefactStore(root, log=lambda m: None)
    art = store.run("mvr", KEY, stage)
    secret = tmp_path / "outside" / "secret.bin"
    secret.parent.mkdir()
    secret.write_bytes(b"secret" * 10)
    return store, art.path, secret


def _refused(store: ArtefactStore, match: str, key=KEY) -> UnsafeArtefactError:
    with _Watch():
        with pytest.raises(UnsafeArtefactError, match=match) as err:
            store.run("mvr", key, lambda out, work: pytest.fail("a refused artefact must not be recomputed over"))
    assert _Watch.outside(store.root) == [], _Watch.outside(store.root)
    return err.value


def _rewrite_meta(path: Path, edit) -> None:
    """What an attacker can do: edit meta.json and recompute its (public) checksum."""
    meta = json.loads((path / "meta.json").read_text())
    edit(meta)
    meta["meta_sha256"] = artefacts._meta_checksum(meta)
    (path / "meta.json").write_text(json.dumps(meta))


# ---------------------------------------------------------------- links and special files


def test_symlink_to_a_file_outside_is_refused_and_not_followed(shared):
    store, path, secret = shared
    (path / "storage" / "x.memmap").unlink()
    (path / "storage" / "x.memmap").symlink_to(secret)
    err = _refused(store, r"holds a symbolic link storage/x.memmap")
    assert str(secret) in str(err) and secret.read_bytes() == b"secret" * 10


def test_symlinked_directory_inside_an_artefact_is_refused(shared):
    store, path, secret = shared
    shutil.rmtree(path / "storage")
    (path / "storage").symlink_to(secret.parent, target_is_directory=True)
    _refused(store, r"holds a symbolic link storage \(to")


def test_artefact_directory_that_is_a_link_is_refused(shared, tmp_path):
    store, path, _ = shared
    elsewhere = tmp_path / "outside" / "copy"
    shutil.move(str(path), elsewhere)
    path.symlink_to(elsewhere, target_is_directory=True)
    _refused(store, rf"artefact {path} is a symbolic link")
    assert (elsewhere / "meta.json").exists()  # neither moved aside nor deleted


def test_meta_json_that_is_a_link_is_refused(shared):
    store, path, secret = shared
    (path / "meta.json").unlink()
    (path / "meta.json").symlink_to(secret)
    _refused(store, r"holds a symbolic link meta.json")


@pytest.mark.parametrize("suffix", [".tmp", ".work", ".corrupt"])
def test_tmp_work_or_corrupt_entry_that_is_a_link_is_refused(tmp_path, suffix):
    store = ArtefactStore(tmp_path / "shared", log=lambda m: None)
    target = tmp_path / "outside"
    target.mkdir()
    (target / "keep.txt").write_text("keep")
    store.path_for("mvr", KEY).with_name(store.path_for("mvr", KEY).name + suffix).symlink_to(target)
    _refused(store, rf"{suffix} is a symbolic link")
    assert sorted(p.name for p in target.iterdir()) == ["keep.txt"]  # nothing written or deleted there


def test_fifo_inside_an_artefact_is_refused_without_reading_it(shared):
    store, path, _ = shared
    os.mkfifo(path / "storage" / "pipe")  # reading it would block forever
    _refused(store, r"holds storage/pipe, which is not a regular file")


# ---------------------------------------------------------------- meta.json naming files outside


@pytest.mark.parametrize("name", ["../../outside/secret.bin", "storage/../../x", "ABSOLUTE"])
def test_meta_json_naming_a_file_outside_its_artefact_is_refused(shared, name):
    store, path, secret = shared
    name = str(secret) if name == "ABSOLUTE" else name
    _rewrite_meta(path, lambda meta: meta["files"].update({name: {"size": 60, "sha256": "0" * 64}}))
    err = _refused(store, r"meta.json records the file .* which is outside its artefact")
    assert repr(name) in str(err) and str(path / "meta.json") in str(err)


# ---------------------------------------------------------------- names and keys


def test_artefact_planted_under_another_keys_name_is_refused(shared):
    store, path, _ = shared
    victim = {"budget": 4}
    shutil.copytree(path, store.path_for("mvr", victim))  # valid records, but of the budget-3 key
    err = _refused(store, r"holds a key whose hash is .* but its directory is named", key=victim)
    assert config_hash(KEY) in str(err) and config_hash(victim) in str(err)


def test_meta_json_whose_key_was_edited_is_refused(shared):
    store, path, _ = shared
    _rewrite_meta(path, lambda meta: meta.update(key={"budget": 99}))
    _refused(store, rf"{path / 'meta.json'} holds a key whose hash is {config_hash({'budget': 99})}")


def test_meta_json_without_a_key_is_refused(shared):
    store, path, _ = shared
    _rewrite_meta(path, lambda meta: meta.pop("key"))
    _refused(store, r"has no key to check the directory name")


# ---------------------------------------------------------------- locks


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_lock_left_by_a_dead_process_is_taken_over_and_removed(tmp_path):
    lines: list[str] = []
    store = ArtefactStore(tmp_path / "shared", log=lines.append)
    lock = store.root / f".{store.path_for('mvr', KEY).name}.lock"
    pid = _dead_pid()
    lock.write_text(json.dumps({"pid": pid, "host": "node7", "since": "2026-12-01T00:00:00"}))
    t0 = time.perf_counter()
    art = store.run("mvr", KEY, stage)
    assert time.perf_counter() - t0 < 30 and not art.skipped
    assert any(line.startswith(f"[lock] {lock.name}: taking over") and f"pid {pid} on host 'node7'" in line
               for line in lines), lines
    assert not lock.exists()  # released: no stale lock is left behind
    assert not list(store.root.glob(".*.lock"))


def test_lock_held_by_a_live_process_is_honoured(tmp_path):
    store = ArtefactStore(tmp_path / "shared", log=lambda m: None)
    lock = store.root / f".{store.path_for('mvr', KEY).name}.lock"
    holder = subprocess.Popen([sys.executable, "-c", (
        "import fcntl, os, sys, time\n"
        f"fd = os.open({str(lock)!r}, os.O_RDWR | os.O_CREAT)\n"
        "fcntl.flock(fd, fcntl.LOCK_EX)\nprint('held', flush=True)\ntime.sleep(1.5)\n")],
        stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    t0 = time.perf_counter()
    store.run("mvr", KEY, stage)
    waited = time.perf_counter() - t0
    holder.wait()
    assert waited > 0.8, f"ran after {waited:.2f} s while another process held the lock"


def test_lock_file_that_is_a_link_is_refused_and_its_target_untouched(tmp_path):
    store = ArtefactStore(tmp_path / "shared", log=lambda m: None)
    victim = tmp_path / "outside.txt"
    victim.write_text("precious")
    (store.root / f".{store.path_for('mvr', KEY).name}.lock").symlink_to(victim)
    _refused(store, r"lock file .*\.lock cannot be opened .* a symbolic link")
    assert victim.read_text() == "precious"  # not truncated, no record written into it


def test_lock_file_hard_linked_to_a_file_elsewhere_is_refused(tmp_path):
    store = ArtefactStore(tmp_path / "shared", log=lambda m: None)
    victim = tmp_path / "outside.txt"
    victim.write_text("precious")
    os.link(victim, store.root / f".{store.path_for('mvr', KEY).name}.lock")
    _refused(store, r"lock file .*\.lock is not a regular file of its own \(2 links\)")
    assert victim.read_text() == "precious"


@pytest.mark.parametrize("plant", ["fifo", "symlink"])
def test_stage_log_that_is_a_fifo_or_a_link_is_refused_without_blocking(tmp_path, plant):
    from torchrl_dr.pipeline.artefacts import STAGE_LOG

    store = ArtefactStore(tmp_path / "shared", log=lambda m: None)
    victim = tmp_path / "outside.txt"
    victim.write_text("precious")
    if plant == "fifo":
        os.mkfifo(store.root / STAGE_LOG)  # opening it for writing would block until a reader came
    else:
        (store.root / STAGE_LOG).symlink_to(victim)
    _refused(store, rf"stage log .*{STAGE_LOG} (cannot be opened|is not a regular file)")
    assert victim.read_text() == "precious"


# ---------------------------------------------------------------- tensors of the wrong shape or dtype


def _env_cfg() -> dict:
    return {"name": "pendulum", "params": {}, "noise_std": 0.0}


def _gp_artefact(tmp_path: Path, edit) -> Path:
    from torchrl_dr.models import GPDynamicsModel
    from torchrl_dr.pipeline import stages

    sim = stages.build_simulator(_env_cfg())
    state = GPDynamicsModel.from_simulator(sim, hyperparams=sim.name).state_dict()
    edit(state)
    path = tmp_path / "mvr-0123456789ab"
    save_atomic(state, path / "model.pt")
    return path


@pytest.mark.parametrize("edit, match", [
    (lambda s: s.__setitem__("lengthscales", s["lengthscales"][:, :-1].clone()), r"'lengthscales' has shape \[2, 2\] and dtype torch.float64; expected shape \[2, 3\]"),
    (lambda s: s.__setitem__("signal_std", s["signal_std"].float()), r"'signal_std' has shape \[2\] and dtype torch.float32; expected shape \[2\] and dtype torch.float64"),
    (lambda s: s.__setitem__("noise_std", s["noise_std"].to(torch.int64)), r"dtype torch.int64; expected .* torch.float64"),
    (lambda s: s.pop("noise_std"), r"missing entries \['noise_std'\]"),
    (lambda s: s.__setitem__("planted", torch.zeros(1)), r"unexpected \['planted'\]"),
])
def test_gp_model_file_of_the_wrong_shape_or_dtype_is_refused(tmp_path, edit, match):
    from torchrl_dr.pipeline import stages

    path = _gp_artefact(tmp_path, edit)
    with pytest.raises(ValueError, match=match) as err:
        stages.load_gp_model(path, _env_cfg())
    assert str(path / "model.pt") in str(err.value)


def test_gp_model_file_of_the_right_shapes_loads(tmp_path):
    from torchrl_dr.pipeline import stages

    stages.load_gp_model(_gp_artefact(tmp_path, lambda s: None), _env_cfg())


def test_sac_actor_file_of_the_wrong_shape_is_refused(tmp_path):
    from torchrl_dr.pipeline import stages
    from torchrl_dr.trainers.sac import make_sac_actor

    sim = stages.build_simulator(_env_cfg())
    low, high = sim.action_bounds
    actor = make_sac_actor(sim.state_dim, low, high, [8])
    state = actor.state_dict()
    first = next(k for k, v in state.items() if v.ndim == 2)
    state[first] = torch.zeros(8, sim.state_dim + 1)
    save_atomic({"state_dict": state, "hidden": [8]}, tmp_path / "actor.pt")
    with pytest.raises(ValueError, match=rf"SAC actor artefact {tmp_path / 'actor.pt'}: entry '{first}' has shape"):
        stages.load_sac_actor(tmp_path, sim)


def test_check_state_dict_refuses_a_non_tensor_entry(tmp_path):
    module = torch.nn.Linear(2, 3)
    with pytest.raises(ValueError, match=r"f.pt: entry 'weight' is a str; expected a tensor"):
        check_state_dict({"weight": "x", "bias": torch.zeros(3)}, module, tmp_path / "f.pt")
    assert check_state_dict(module.state_dict(), module, tmp_path / "f.pt") is not None
