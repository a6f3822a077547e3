"""A spread of configurations away from the paper point, for the accuracy tests.

Soft and very stiff legs, heavy damping, a 2 kg and an 80 kg robot (same Froude number
and relative stiffness as the paper's), stairs up and down, every compensation strategy,
hopping and the passive SLIP. Some of them fall: a failure must be the same failure as
the oracle's, at the same stride.
"""
import numpy as np
from slipjax import Params, terrain as T

def small(**kw):   # 2 kg robot, r0 0.2 m, same Froude number and relative stiffness
    return Params.paper(m=2.0, r0=0.2, y_des=0.227, y0=0.227, xd_des=1.46, vx0=1.46, k=1900.0, c=1.0, **kw)
def big(**kw):     # 80 kg human-scale runner
    return Params.paper(m=80.0, r0=1.0, y_des=1.135, y0=1.135, xd_des=3.25, vx0=3.25, k=15000.0, c=30.0, **kw)

def spread():
    flat = T.flat()
    up, down = T.stairs(step=0.10), T.stairs(step=-0.15)
    out = []
    out.append(("k=2000 at 1.5 m/s", Params.paper(k=2000.0, xd_des=1.5, vx0=1.5), flat))  # falls at 4
    for k in (6000.0, 20000.0, 1e5, 1e6):
        out.append((f"k={k:g}", Params.paper(k=k), flat))
    for c in (0.0, 100.0, 300.0):
        out.append((f"c={c:g}", Params.paper(c=c), flat))
    out.append(("c=300,k=20000", Params.paper(c=300.0, k=20000.0), flat))
    out.append(("small", small(), flat))
    out.append(("small-up", small(), T.stairs(step=0.03, length=3.0, start=3.0)))
    out.append(("big", big(), flat))
    out.append(("big-down", big(), T.stairs(step=-0.2, length=12.0, start=10.0)))
    out.append(("stairs-up", Params.paper(), up))
    out.append(("stairs-down", Params.paper(), down))
    out.append(("stairs-down-k20000", Params.paper(k=20000.0), down))
    out.append(("cfc", Params.paper(strategy="cfc"), flat))
    out.append(("ric", Params.paper(strategy="ric"), flat))
    out.append(("ric-k20000", Params.paper(strategy="ric", k=20000.0), flat))
    out.append(("hop", Params.hopping(), flat))
    out.append(("hop-k1e5", Params.hopping(k=1e5), flat))
    out.append(("none", Params.paper(strategy="none"), flat))
    out.append(("passive", Params.paper(m=80.0, k=20000.0, r0=1.0, c=0.0, controller="fixed",
                                        theta_td=np.deg2rad(22.0), y0=1.0, vx0=5.0, xd_des=5.0, y_des=1.0), flat))
    out.append(("fast", Params.paper(xd_des=5.0, vx0=5.0, k=10000.0), flat))
    return out
