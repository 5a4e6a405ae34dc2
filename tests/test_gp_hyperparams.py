"""The GP hyperparameter tables, read from the package's gp_hyperparams.json: the values the
module held as Python literals before, float for float, and the GPs built from them."""

from __future__ import annotations

import hashlib
import json
from importlib import resources

import torch

from torchrl_dr import gp_hyperparams as hp
from torchrl_dr.envs.factory import make_simulator
from torchrl_dr.models.gp import GPDynamicsModel

#: sha256 of the tables as the module held them in Python literals (canonical JSON: a float's repr
#: round-trips, so equal digests mean equal floats)
LITERAL_TABLES_SHA256 = "06d27cc3ae78b0d2d439343b78f93829500f8bffc2ef772e3fda043ac064f755"


def _leaves(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _leaves(v)
    elif isinstance(x, (list, tuple)):
        for v in x:
            yield from _leaves(v)
    else:
        yield x


def test_tables_are_the_former_literals_float_for_float():
    tables = {"tables": {"pendulum": hp.PENDULUM, "cartpole": hp.CARTPOLE, "reacher_published": hp.REACHER_PUBLISHED,
                         "reacher_fit": hp.REACHER_FIT}, "hyperparams": hp.HYPERPARAMS, "source": list(hp.REACHER_SOURCE)}
    assert hashlib.sha256(json.dumps(tables, sort_keys=True).encode()).hexdigest() == LITERAL_TABLES_SHA256
    # a few entries, as the literals wrote them
    assert hp.PENDULUM["lengthscales"][0] == [2.27, 7.73, 138.94] and hp.PENDULUM["signal_std"] == [0.54, 0.22]
    assert hp.CARTPOLE["lengthscales"][2][4] == 1176016.0 and hp.CARTPOLE["signal_std"][2] == 11.59
    assert hp.REACHER_PUBLISHED["signal_std"][2:4] == [1e-6, 1e-6]
    assert hp.REACHER_FIT["lengthscales"][5][1] == 0.1014
    assert hp.REACHER_SOURCE == ("published", "fit", "published", "published", "published", "published", "fit", "fit")


def test_table_shapes_and_types():
    for name, (ds, da) in {"pendulum": (2, 1), "cartpole": (4, 1), "reacher": (8, 2)}.items():
        table = hp.HYPERPARAMS[name]
        assert set(table) == {"lengthscales", "signal_std", "noise_std"}, name
        assert [len(row) for row in table["lengthscales"]] == [ds + da] * ds, name
        assert len(table["signal_std"]) == ds and table["noise_std"] == 0.01, name
        assert all(type(v) is float for v in _leaves(table)), name
    for s, src in enumerate(hp.REACHER_SOURCE):
        chosen = hp.REACHER_PUBLISHED if src == "published" else hp.REACHER_FIT
        assert hp.HYPERPARAMS["reacher"]["lengthscales"][s] == chosen["lengthscales"][s]
        assert hp.HYPERPARAMS["reacher"]["signal_std"][s] == chosen["signal_std"][s]


def test_the_tables_are_package_data():
    text = resources.files("torchrl_dr").joinpath(hp.TABLES_FILE).read_text(encoding="utf-8")
    assert json.loads(text)["tables"]["pendulum"] == hp.PENDULUM


def test_gp_built_from_the_tables_carries_them():
    for name in ("pendulum", "cartpole", "reacher"):
        model = GPDynamicsModel.from_simulator(make_simulator(name), hyperparams=name)
        table = hp.HYPERPARAMS[name]
        assert torch.equal(model.lengthscales, torch.tensor(table["lengthscales"], dtype=torch.float64)), name
        assert torch.equal(model.signal_std, torch.tensor(table["signal_std"], dtype=torch.float64)), name
