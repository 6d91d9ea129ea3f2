"""force_top's build and vectors: traces of the afsmc-eq-fixed firmware model (FixedForceController,
what ``closedloop.registry.make_controller("afsmc-eq-fixed")`` gives).

``road_trace``: a closed-loop afsmc-eq-fixed run (``run_closed_loop``) whose full sensor rows
(the DBC frame's five columns, PL and xv) are replayed into a fresh controller (its commands must
equal the loop's); ``raw_trace``: raw (n, 4, 7) frames straight into the integer step
(``extreme_frames`` / ``random_frames``: top_vectors' stimulus over the seven-column range). Per
sample: the raw inputs, the outer law's internals, the inner loop's internals, phi_hat, the inner
state, the ring position and the status, which the RTL must reproduce bit for bit.
"""

from __future__ import annotations

import shutil

import numpy as np

from firmware_model import export
from firmware_model.export.layout import CONTROLLER_EQ
from firmware_model.fixed import force_loop as fl
from firmware_model.fixed.force_tables import (FI_NAMES, FS_DV, FS_DVMS, FS_FDP, FS_FDR, FS_KFF, FS_STARTED, FS_XVR,
                                               FULL_RAW_MAX, N_FI)
from firmware_model.fixed.formats import load_table
from firmware_model.fixed.tables import INTERNAL_NAMES, N_INT

from hdl_ref import RTL_DIR, force_top, gen, runner, top
from hdl_ref.tb import top_vectors

#: model state columns in force_top's state word order (STATE_OUT, then started)
STATE_COLS = (FS_FDR, FS_FDP, FS_DV, FS_XVR, FS_KFF, FS_DVMS, FS_STARTED)
ROADS = (("iso8608:D", "braking", 25.0), ("bump:0.05", "cornering", 15.0))


def gains():
    from firmware_model.gains import GAINS_DIR, load_gains

    return load_gains(GAINS_DIR / "afsmc_eq.json")


def varied_gains():
    """The afsmc-eq gains with a FOPID trim that differs per corner (Kp, Ki, Kd, lambda, eta, ga):
    the shipped gains switch the trim off (Kp = Ki = Kd = 0) and give every corner the same GL
    weights, so a corner's weight row or ring taken for another's would be invisible with them."""
    import dataclasses

    g = gains()
    inner = tuple(dataclasses.replace(gi, kp=40.0 + 30.0 * c, ki=150.0 + 250.0 * c, kd=0.4 + 0.5 * c,
                                      lam=0.25 + 0.2 * c, eta=0.3 + 0.15 * c, ga=2.0 + 2.0 * c)
                  for c, gi in enumerate(g.inner))
    return dataclasses.replace(g, inner=inner)


GAIN_SETS = {"afsmc_eq": gains, "varied": varied_gains}


def controller(gset: str = "afsmc_eq"):
    from closedloop.registry import make_controller

    fx = make_controller("afsmc-eq-fixed", GAIN_SETS[gset]())
    assert isinstance(fx, fl.FixedForceController) and fx.name == "afsmc-eq-fixed"
    return fx


def _record(n):
    return {"sin": np.zeros((n, 4, 7), dtype=np.int64), "internals": np.zeros((n, 4, N_INT), dtype=np.int64),
            "fint": np.zeros((n, 4, N_FI), dtype=np.int64), "phi": np.zeros((n, 4), dtype=np.int64),
            "state": np.zeros((n, 4, len(STATE_COLS)), dtype=np.int64), "pos": np.zeros(n, dtype=np.int64),
            "status": np.zeros((n, 20), dtype=np.int64), "u": np.zeros((n, 4), dtype=np.int64)}


def _take(fx, rec, k):
    rec["sin"][k] = fx._sfull
    rec["internals"][k] = fx.internals
    rec["fint"][k] = fx.inner_internals
    rec["phi"][k] = fx._state[:, 0]
    rec["state"][k] = fx._fstate[:, list(STATE_COLS)]
    rec["pos"][k] = fx._tpos[0]
    rec["status"][k] = fx.status
    rec["u"][k] = fx._u_raw


def road_trace(road: str, torque: str, speed_mps: float, duration_s: float, seed: int = 5, reset_at=(),
               gset: str = "afsmc_eq") -> dict:
    """A closed-loop afsmc-eq-fixed run replayed into a fresh controller (reset before the samples
    in ``reset_at``; the commands equal the loop's up to the first reset)."""
    from closedloop.loop import run_closed_loop
    from plant.model import X_PL, X_XV
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    ex = make_excitation(road, torque, duration_s=duration_s, speed_mps=speed_mps, seed=seed, vehicle=v)
    run = run_closed_loop(v, ex, "afsmc-eq-fixed", gains=GAIN_SETS[gset]())
    full = np.concatenate([run.sensors, run.x[:, None, X_PL:X_PL + 4].transpose(0, 2, 1),
                           run.x[:, None, X_XV:X_XV + 4].transpose(0, 2, 1)], axis=2)
    fx = controller(gset)
    n = full.shape[0]
    rec = _record(n)
    first = min(reset_at, default=n)
    for k in range(n):
        if k in reset_at:
            fx.reset()
        u = fx.step(full[k])
        assert k >= first or np.array_equal(u, run.u[k]), k  # the replay is the loop's controller
        _take(fx, rec, k)
    rec.update(name=f"{road} {torque} {speed_mps:g} m/s {gset}", reset_at=tuple(reset_at), gset=gset)
    return rec


def raw_trace(frames, name: str = "raw", gset: str = "afsmc_eq") -> dict:
    """Raw (n, 4, 7) frames (inside the DBC ranges) through a fresh controller's integer step."""
    frames = np.ascontiguousarray(frames, dtype=np.int64)
    fx = controller(gset)
    rec = _record(frames.shape[0])
    for k in range(frames.shape[0]):
        fx.step_raw(frames[k])
        _take(fx, rec, k)
    rec.update(name=f"{name} {gset}", reset_at=(), gset=gset)
    return rec


def extreme_frames(n: int, seed: int = 7) -> np.ndarray:
    return top_vectors.extreme_frames(n, seed, rmax=FULL_RAW_MAX)


def random_frames(n: int, seed: int = 11) -> np.ndarray:
    return top_vectors.random_frames(n, seed, rmax=FULL_RAW_MAX)


def build(sim: str, gset: str = "afsmc_eq"):
    """force_top with a gain set's $readmemh files (``afsmc gains export --controller
    afsmc-eq-fixed``'s writer), the formats include, built once for sim; (build dir, design). The
    RTL is the committed one for every gain set (the tables only load)."""
    gdir = runner.build_root() / sim / f"force_top_gen_{gset}"
    if gdir.exists():
        shutil.rmtree(gdir)
    gdir.mkdir(parents=True)
    doc, _ = export.build_document(GAIN_SETS[gset](), controller=CONTROLLER_EQ)
    res = export.write_document(doc, gdir / "tables")
    d = force_top.design(files={n: str(p) for n, p in res.memh_paths.items()})
    (gdir / "force_top.v").write_text(d.verilog)
    gen.formats_header(load_table(), gdir / top.FORMATS_INCLUDE)
    sources = [RTL_DIR / f for f in force_top.SOURCES[:-1]] + [gdir / "force_top.v"]
    return runner.build(sim, f"force_top_{gset}", sources, "force_top", includes=[gdir]), d


OUTPUTS = ("u", "phi", "state", "pos", "sat_cnt", "err", "dbg")


def vectors(d: force_top.ForceTopDesign, tr: dict) -> dict:
    t = load_table()
    return {"sin_w": sum(w for _, _, w in d.sin_layout), "sin_layout": d.sin_layout, "u_bits": t["u"].total_bits,
            "u_frac": t["u"].frac_bits, "sin": tr["sin"].tolist(), "reset_at": list(tr["reset_at"]),
            "outputs": list(OUTPUTS), **({"cnt_read": len(force_top.SAT_ORDER)} if d.cnt_slots else {})}


def decode(d: force_top.ForceTopDesign, res: dict) -> dict:
    """RTL results -> arrays shaped like the model's record (columns the top does not expose: 0)."""
    t = load_table()
    n = len(res["u"])
    internals = np.zeros((n, 4, N_INT), dtype=np.int64)
    fint = np.zeros((n, 4, N_FI), dtype=np.int64)
    where = [(internals, INTERNAL_NAMES.index(c[2:])) if c.startswith("o_") else (fint, FI_NAMES.index(c[2:]))
             for c, _, _, _ in d.layout]
    for k in range(n):
        bus = int(res["dbg"][k])
        for c in range(4):
            sl = bus >> (c * d.dbg_w)
            for (arr, col), (_, off, w, s) in zip(where, d.layout):
                r = (sl >> off) & ((1 << w) - 1)
                arr[k, c, col] = r - (1 << w) if s and r >> (w - 1) else r
    st_fmts = [t[force_top.fpg.STATE_INPUTS[s]] for s, _ in force_top.STATE_OUT]
    state = np.zeros((n, 4, len(STATE_COLS)), dtype=np.int64)
    for k in range(n):
        v = int(res["state"][k])
        for c in range(4):
            sl, off = v >> (c * d.st_w), 0
            for j, f in enumerate(st_fmts):
                w = f.total_bits
                r = (sl >> off) & ((1 << w) - 1)
                state[k, c, j] = r - (1 << w) if f.signed and r >> (w - 1) else r
                off += w
            state[k, c, -1] = (sl >> off) & 1
    split = top_vectors.split
    return {"u": np.array([split(u, t["u"].total_bits, 4, True) for u in res["u"]]),
            "phi": np.array([split(p, t["phi"].total_bits, 4, True) for p in res["phi"]]),
            "state": state, "pos": np.array(res["pos"]),
            "sat": np.array([split(s, 32, len(force_top.SAT_ORDER), False) for s in res["sat_cnt"]]),
            "err": np.array(res["err"]), "internals": internals, "fint": fint, "cycles": res["cycles"]}


def compared_columns(d: force_top.ForceTopDesign) -> tuple[list, list]:
    """(internals columns, FI columns) the top exposes on its debug bus."""
    oc = [INTERNAL_NAMES.index(c[2:]) for c, _, _, _ in d.layout if c.startswith("o_")]
    ic = [FI_NAMES.index(c[2:]) for c, _, _, _ in d.layout if c.startswith("i_")]
    return oc, ic


def model_counters(status) -> np.ndarray:
    """status rows -> force_top's sat_cnt order (status[1..3], then [8..19])."""
    s = np.asarray(status)
    return np.concatenate([s[..., 1:4], s[..., 8:20]], axis=-1)
