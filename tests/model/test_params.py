"""Validation: every bad input raises a clear ValueError before anything compiles."""

import numpy as np
import pytest

from slipjax import Params, SimConfig, run, terrain
from slipjax.model.params import FLOAT_FIELDS, RANGES


@pytest.mark.parametrize("name", FLOAT_FIELDS)
def test_out_of_range_value_names_parameter_and_range(name):
    lo, hi, lo_inc, hi_inc = RANGES[name]
    bad = lo - 1.0 if lo_inc else lo
    with pytest.raises(ValueError, match=rf"parameter {name}=.*out of range: need .*{name}"):
        run(Params.paper(**{name: bad}), terrain.flat(), SimConfig(n_strides=1))
    for v in (np.nan, np.inf):
        with pytest.raises(ValueError, match=name):
            run(Params.paper(**{name: v}), terrain.flat(), SimConfig(n_strides=1))


def test_bad_element_in_a_batch_is_caught():
    k = np.full(8, 6000.0)
    k[5] = -1.0
    with pytest.raises(ValueError, match="parameter k=-1"):
        run(Params.paper(k=k))


def test_categorical_and_names():
    with pytest.raises(ValueError, match="strategy must be one of vsc, cfc, ric, none"):
        Params.paper(strategy="pid")
    with pytest.raises(ValueError, match="unknown parameter.*valid names"):
        Params.paper().replace(stiffness=1.0)
    with pytest.raises(ValueError, match="strategy"):
        run(Params.paper(strategy=7))


@pytest.mark.parametrize("cfg,match", [
    (SimConfig(dt=0.0), "dt"), (SimConfig(dt=0.5), "dt"), (SimConfig(n_strides=0), "n_strides"),
    (SimConfig(loop="for"), "loop"), (SimConfig(max_stance=-1.0), "max_stance"),
])
def test_bad_config(cfg, match):
    with pytest.raises(ValueError, match=match):
        run(Params.paper(), terrain.flat(), cfg)


def test_bad_terrain():
    with pytest.raises(ValueError, match="strictly increasing"):
        terrain.profile([1.0, 0.5], [0, 0, 0])
    with pytest.raises(ValueError, match="shape"):
        terrain.profile([1.0, 2.0], [0, 0])
    with pytest.raises(ValueError, match="amplitude"):
        terrain.rough(amplitude=-0.1)


def test_physically_meaningful_extremes_run():
    """Human scale (m = 80 kg, k = 8200-20000 N/m, r0 = 1 m) and a small robot run."""
    for k in (8200.0, 20000.0):
        r = run(Params.paper(m=80.0, k=k, r0=1.0, y0=1.1, y_des=1.1, vx0=3.0, xd_des=3.0),
                terrain.flat(), SimConfig(n_strides=1))
        assert r.status in (0,) or r.fail_stride >= 1
    r = run(Params.paper(m=0.5, k=300.0, r0=0.1, y0=0.11, y_des=0.11, vx0=0.5, xd_des=0.5, c=0.1),
            terrain.flat(), SimConfig(n_strides=1))
    assert r.fail_stride in (0, 1)
