"""afsmc_top's build and its vectors: closed-loop and raw-stimulus traces of the firmware model.

``trace(road, torque, duration_s)``: ``closedloop.loop.run_closed_loop(..., "afsmc-fixed",
can_quantization=True)`` records the sensors the controller saw; replaying them into a fresh
``FixedController`` gives every sample's raw inputs, internals, phi_hat, ring position and status,
which the RTL must reproduce bit for bit (the replay's commands are checked against the loop's).
``raw_trace(sin)``: the same record for raw sensor frames fed straight to the integer step
(``extreme_frames``: every saturating point with both signs; ``random_frames``: long random
sequences), so paths the closed loop never reaches are compared too.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from firmware_model import export
from firmware_model.fixed.controller import FixedController
from firmware_model.fixed.formats import load_table
from firmware_model.fixed.tables import I_IN, N_INT
from firmware_model.gains import default_gains

from hdl_ref import RTL_DIR, gen, runner, top

ROADS = (("iso8608:C", "braking"), ("bump:0.05", "cornering"), ("random:0.03", "braking"))


def gains():
    return default_gains("afsmc")


def trace(road: str, torque: str, duration_s: float, seed: int = 2, reset_at: tuple = ()) -> dict:
    """``reset_at``: samples before which the controller is reset (``FixedController.reset()``;
    the RTL gets ``rst``); the replayed commands equal the loop's only up to the first reset."""
    from closedloop.loop import run_closed_loop
    from plant.params import VehicleParams
    from plant.sim import make_excitation

    v = VehicleParams()
    ex = make_excitation(road, torque, duration_s=duration_s, seed=seed, vehicle=v)
    run = run_closed_loop(v, ex, "afsmc-fixed", gains=gains(), can_quantization=True)
    fx = FixedController(gains())
    n = run.sensors.shape[0]
    sin = np.zeros((n, 4, 5), dtype=np.int64)
    internals = np.zeros((n, 4, N_INT), dtype=np.int64)
    phi = np.zeros((n, 4), dtype=np.int64)
    pos = np.zeros(n, dtype=np.int64)
    status = np.zeros((n, 8), dtype=np.int64)
    from canframes.codec import quantize_command

    first_reset = min(reset_at, default=n)
    for k in range(n):
        if k in reset_at:
            fx.reset()
        u = fx.step(run.sensors[k])
        # the replay is the loop's controller: the same command frames
        assert k >= first_reset or np.array_equal(quantize_command(u), run.u[k]), k
        internals[k] = fx.internals
        sin[k] = internals[k][:, I_IN:I_IN + 5]
        phi[k] = fx.phi_raw
        pos[k] = fx.ring_position
        status[k] = fx.status
    return {"road": road, "torque": torque, "sin": sin, "internals": internals, "phi": phi, "pos": pos,
            "status": status, "hist": fx.history_raw, "run": run, "reset_at": tuple(reset_at)}


def _record(n):
    return {"sin": np.zeros((n, 4, 5), dtype=np.int64), "internals": np.zeros((n, 4, N_INT), dtype=np.int64),
            "phi": np.zeros((n, 4), dtype=np.int64), "pos": np.zeros(n, dtype=np.int64),
            "status": np.zeros((n, 8), dtype=np.int64)}


def raw_trace(sin, name: str = "raw") -> dict:
    """Raw frames (n, 4, 5) int64 (inside the DBC range: what quantise_inputs can give) through a
    fresh FixedController's integer step; every sample's internals, phi_hat, ring position, status."""
    sin = np.ascontiguousarray(sin, dtype=np.int64)
    fx = FixedController(gains())
    n = sin.shape[0]
    rec = _record(n)
    for k in range(n):
        fx.step_raw(sin[k])
        rec["internals"][k] = fx.internals
        rec["phi"][k] = fx.phi_raw
        rec["pos"][k] = fx.ring_position
        rec["status"][k] = fx.status
    rec["sin"][...] = sin
    rec.update({"road": name, "torque": None, "hist": fx.history_raw, "run": None, "reset_at": ()})
    return rec


def extreme_frames(n: int, seed: int = 7, rmax=None) -> np.ndarray:
    """Raw frames at the extremes: per corner and column a sign and a magnitude in {full range,
    half, 1e-3, 0} held for 1-60 samples, so the integral builds up and every saturating point
    (x clip, s, Fd, e, u_i, u) clamps with both signs (tests/test_hdl_top.py checks the coverage).
    rmax: the columns' raw limits (None: the DBC frame's five, tables.IN_RAW_MAX)."""
    from firmware_model.fixed.tables import IN_RAW_MAX

    rng = np.random.default_rng(seed)
    rmax = np.array(IN_RAW_MAX if rmax is None else rmax, dtype=np.int64)
    out = np.zeros((n, 4, rmax.size), dtype=np.int64)
    k = 0
    while k < n:
        hold = int(rng.integers(1, 61))
        sign = rng.choice([-1, 1], (4, rmax.size))
        mag = rng.choice([1.0, 0.5, 1e-3, 0.0], (4, rmax.size))
        out[k:k + hold] = np.round(sign * mag * rmax).astype(np.int64)
        k += hold
    return out


def random_frames(n: int, seed: int = 11, rmax=None) -> np.ndarray:
    """Random raw frames over the whole DBC range, mixing small, moderate and full-scale values
    (each column's magnitude class drawn per sample), so the state is driven everywhere.
    rmax: as extreme_frames."""
    from firmware_model.fixed.tables import IN_RAW_MAX

    rng = np.random.default_rng(seed)
    rmax = np.array(IN_RAW_MAX if rmax is None else rmax, dtype=np.int64)
    scale = rng.choice([3e-4, 2e-2, 1.0], (n, 4, rmax.size))
    return np.round(rng.uniform(-1.0, 1.0, (n, 4, rmax.size)) * scale * rmax).astype(np.int64)


def build_top(sim: str):
    """Generate afsmc_top (checked against the committed file), the formats include and the
    gains' $readmemh files (``afsmc gains export``'s writer), then build it once for sim."""
    root = runner.build_root() / sim
    gdir = root / "top_gen"
    if gdir.exists():
        shutil.rmtree(gdir)
    gdir.mkdir(parents=True)
    doc, _ = export.build_document(gains())
    res = export.write_document(doc, gdir / "tables")
    d = top.design(files={n: str(p) for n, p in res.memh_paths.items()})
    (gdir / "afsmc_top.v").write_text(d.verilog)
    gen.formats_header(load_table(), gdir / top.FORMATS_INCLUDE)
    sources = [RTL_DIR / f for f in top.TOP_SOURCES[:-1]] + [gdir / "afsmc_top.v"]
    bdir = runner.build(sim, "top", sources, "afsmc_top", includes=[gdir])
    return bdir, d


def vectors(d: top.TopDesign, tr: dict | None = None, loop: dict | None = None) -> dict:
    t = load_table()
    v = {"sin_w": sum(w for _, _, w in d.sin_layout), "sin_layout": d.sin_layout,
         "u_bits": t["u"].total_bits, "u_frac": t["u"].frac_bits}
    if tr is not None:
        v["sin"] = tr["sin"].tolist()
        v["reset_at"] = list(tr.get("reset_at", ()))
    if loop is not None:
        v["loop"] = loop
    return v


def split(value: int, width: int, n: int, signed: bool) -> list[int]:
    out = []
    for c in range(n):
        r = (value >> (c * width)) & ((1 << width) - 1)
        out.append(r - (1 << width) if signed and r >> (width - 1) else r)
    return out


def decode(d: top.TopDesign, res: dict) -> dict:
    """RTL results -> arrays shaped like the model's trace."""
    t = load_table()
    n = len(res["u"])
    internals = np.zeros((n, 4, N_INT), dtype=np.int64)
    for k in range(n):
        bus = int(res["dbg"][k])
        for c in range(4):
            sl = bus >> (c * d.dbg_w)
            for col, (_, off, w, s) in enumerate(d.layout):
                r = (sl >> off) & ((1 << w) - 1)
                internals[k, c, col] = r - (1 << w) if s and r >> (w - 1) else r
    return {"u": np.array([split(u, t["u"].total_bits, 4, True) for u in res["u"]]),
            "phi": np.array([split(p, t["phi"].total_bits, 4, True) for p in res["phi"]]),
            "pos": np.array(res["pos"]), "sat": np.array([split(s, 32, 6, False) for s in res["sat_cnt"]]),
            "err": np.array(res["err"]), "internals": internals, "cycles": res["cycles"]}
