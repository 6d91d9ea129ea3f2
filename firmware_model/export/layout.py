"""Which tables a controller's export holds, and how they map back onto the integer kernel's arrays.

Three controllers are exported (docs/firmware_tables.md):

- `afsmc-fixed` (schema version 1): `build_tables(...).items()`, the AFSMC with the legacy FOPID
  loop (`fixed.controller.fixed_step`), unchanged since version 1;
- `afsmc-force-fixed` (version 2): every constant `fixed.force_loop.fixed_force_step` reads — the
  outer-law tables `controller.afsmc_outer` uses (FORCE_OUTER_TABLES: the legacy FOPID's gains, its
  limits and its 4 x L GL weights are not run by this controller and not exported) and every
  inner-loop constant of `build_force_tables` (`ForceTables.items()`), each named INNER_PREFIX + its
  force_tables name (`il_c_kf`, `il_trim_w_int`, ...; the prefix keeps `il_kinvf` apart from the
  outer law's `kinvf`);
- `afsmc-eq-fixed` (version 3): afsmc-force-fixed's tables plus stage E's (the equivalent control,
  `force_tables.EQ_NAMES`: 11 per-corner constants (the end stop's eq_d_end, eq_k_end among them) and the globals `eq_on`, `eq_one`, `eq_fd_lim`),
  in `ForceTables.items()` order (stage E's per-corner constants after `kff0`, its globals after
  `dvms_floor`). An afsmc-force-fixed export never holds them (its kernel runs with them 0: stage
  E skipped); an afsmc-eq-fixed export always does.

`kernel_arrays(controller, arrays, build, table)` assembles the kernel's arrays from the exported
integers alone (entries the controller does not read are left 0), so a test can run the kernel on
tables loaded back from a file and show that the export holds everything it needs.
"""

from __future__ import annotations

import numpy as np

from afsmc_common import ConfigError
from firmware_model.gains import CORNER_NAMES

CONTROLLER_FIXED = "afsmc-fixed"
CONTROLLER_FORCE = "afsmc-force-fixed"
CONTROLLER_EQ = "afsmc-eq-fixed"
#: schema version of each controller's export (a version names its controller)
CONTROLLER_SCHEMA = {CONTROLLER_FIXED: 1, CONTROLLER_FORCE: 2, CONTROLLER_EQ: 3}
#: the controllers that run the inner force loop (fixed_force_step; version 2 and later)
INNER_LOOP_CONTROLLERS = (CONTROLLER_FORCE, CONTROLLER_EQ)
SCHEMA_CONTROLLER = {v: k for k, v in CONTROLLER_SCHEMA.items()}
INNER_PREFIX = "il_"
#: outer-law tables fixed_force_step reads (through controller.afsmc_outer: fuzzy basis, surface, Fd, phi)
FORCE_OUTER_TABLES = ("kx", "kv", "cz", "kcz", "kmu", "khm", "g2h", "m2h", "clip", "centres", "inv_w",
                      "s_limit", "fd_limit", "gauss_table", "recip_seed")
#: trim memory of the inner loop unless set (FixedForceController's and the float loop's default)
DEFAULT_TRIM_MEMORY_LEN = 64


def check_controller(controller) -> str:
    if controller not in CONTROLLER_SCHEMA:
        raise ConfigError(f"controller {controller!r} has no firmware tables (allowed: {', '.join(CONTROLLER_SCHEMA)})")
    return controller


def check_equivalent(controller: str, gains) -> None:
    """afsmc-eq-fixed needs the gain set's equivalent block; the other exports refuse one (they
    would drop the equivalent control silently). One-line ConfigError."""
    has = getattr(gains, "equivalent", None) is not None
    if controller == CONTROLLER_EQ and not has:
        raise ConfigError(f"the {CONTROLLER_EQ} export needs a gain set with an 'equivalent' block (the equivalent "
                          f"control's gains, as gains/afsmc_eq.json); this one has none (export it as "
                          f"{CONTROLLER_FORCE})")
    if controller != CONTROLLER_EQ and has:
        raise ConfigError(f"the gain set has an 'equivalent' block ({CONTROLLER_EQ}), which the {controller} export "
                          f"does not carry; export it with --controller {CONTROLLER_EQ}")


def build_for(controller: str, gains, config, table, inner_config=None, trim_memory_len=DEFAULT_TRIM_MEMORY_LEN):
    """FirmwareTables (afsmc-fixed) or ForceTables (afsmc-force-fixed, afsmc-eq-fixed: stage E on
    from the gain set's equivalent block); ConfigError if a constant does not fit or the gain set's
    equivalent block does not match the controller. The builders are looked up at call time
    (tests memoise them)."""
    from firmware_model.fixed import force_tables, tables

    check_controller(controller)
    check_equivalent(controller, gains)
    if controller == CONTROLLER_FIXED:
        return tables.build_tables(gains, config, table)
    return force_tables.build_force_tables(gains, config, inner_config, None, trim_memory_len, table)


def items_for(controller: str, built) -> list:
    """[(name, Fmt, int64 array)] in load order: what the export of `controller` holds."""
    from firmware_model.fixed.force_tables import FP_EQ_ON

    if check_controller(controller) == CONTROLLER_FIXED:
        return [(n, f, np.asarray(a, dtype=np.int64)) for n, f, a in built.items()]
    if bool(built.fpc[FP_EQ_ON]) != (controller == CONTROLLER_EQ):
        raise ConfigError(f"the {controller} export takes tables with stage E "
                          f"{'on' if controller == CONTROLLER_EQ else 'off'} (force_tables FP_EQ_ON)")
    outer = {n: (f, a) for n, f, a in built.outer.items()}
    out = [(n, outer[n][0], np.asarray(outer[n][1], dtype=np.int64)) for n in FORCE_OUTER_TABLES]
    out += [(INNER_PREFIX + n, f, np.asarray(a, dtype=np.int64)) for n, f, a in built.items()]
    return out


def build_params(controller: str, built) -> dict:
    """payload.build: the parameters the kernel takes besides the tables (LUT shift, Newton steps, L)."""
    outer = built if check_controller(controller) == CONTROLLER_FIXED else built.outer
    b = {"corners": list(CORNER_NAMES)}
    if getattr(outer, "gauss_lut", None) is not None:
        b.update(gauss_log2_step=int(outer.gauss_lut.log2_step), gauss_d_max=float(outer.gauss_lut.d_max),
                 gauss_shift=int(outer.gauss_lut.shift))
    if getattr(outer, "recip_lut", None) is not None:
        b.update(recip_seed_bits=int(outer.recip_lut.seed_bits), recip_iterations=int(outer.recip_lut.iterations))
    if controller in INNER_LOOP_CONTROLLERS:
        b["trim_memory_len"] = int(built.tw_int.shape[1])
    return b


def kernel_arrays(controller: str, arrays: dict, build: dict, table) -> dict:
    """The kernel's constant arrays from exported integers (name -> int64 array) and payload.build:
    afsmc-fixed: fc, kc, pc, gauss, seed, w_int, w_der (fixed_step); afsmc-force-fixed and
    afsmc-eq-fixed: fc, kc, pc, gauss, seed, ffc, fkc, fpc, tw_int, tw_der (fixed_force_step; stage
    E's constants, FP_EQ_ON among them, from the file for afsmc-eq-fixed, 0 for afsmc-force-fixed).
    Format codes from `table`. ConfigError if a table the controller reads is missing."""
    from firmware_model.fixed import force_tables as FT, tables as T

    check_controller(controller)
    a = {n: np.asarray(v, dtype=np.int64) for n, v in arrays.items()}
    fc = np.array([table[n].code for n in T.FMT_NAMES], dtype=np.int64)
    kc = np.zeros((4, T.N_K), dtype=np.int64)
    pc = np.zeros(T.N_P, dtype=np.int64)
    for k, name in enumerate(T.K_NAMES):
        if name in a:
            kc[:, k] = a[name]
    slots = {"kx": (T.P_KX, 4), "kv": (T.P_KV, 1), "kinvf": (T.P_KINVF, 1), "kf": (T.P_KF, 1),
             "clip": (T.P_CLIP, 1), "centres": (T.P_C0, 5), "inv_w": (T.P_INV_W, 1), "s_limit": (T.P_S_LIM, 1),
             "fd_limit": (T.P_FD_LIM, 1), "e_limit": (T.P_E_LIM, 1), "integral_clamp": (T.P_ICLAMP, 1),
             "u_max": (T.P_UMAX, 1)}
    for name, (at, n) in slots.items():
        if name in a:
            pc[at:at + n] = a[name]
    pc[T.P_SHIFT] = int(build["gauss_shift"])
    pc[T.P_ITER] = int(build["recip_iterations"])
    out = {"fc": fc, "kc": kc, "pc": pc, "gauss": a["gauss_table"].copy(), "seed": a["recip_seed"].copy()}
    if controller == CONTROLLER_FIXED:
        out.update(w_int=a["w_int"].copy(), w_der=a["w_der"].copy())
        return out
    p = INNER_PREFIX
    stage_e = controller == CONTROLLER_EQ  # afsmc-force-fixed: stage E's constants are 0 (skipped)
    reads = [n for n in FT.FK_NAMES + tuple(n for k, n in enumerate(FT.FP_NAMES) if FT.FP_FMT[k] is not None)
             if stage_e or n not in FT.EQ_NAMES] + ["trim_w_int", "trim_w_der"]
    lack = [p + n for n in reads if p + n not in a]
    if lack:
        raise ConfigError(f"the {controller} kernel reads tables {lack} that are not given")
    ffc = np.array([table[n].code for n in FT.FFMT_NAMES], dtype=np.int64)
    fkc = np.zeros((4, FT.N_FK), dtype=np.int64)
    for k, name in enumerate(FT.FK_NAMES):
        if name in reads:
            fkc[:, k] = a[p + name]
    fpc = np.zeros(FT.N_FP, dtype=np.int64)
    for k, name in enumerate(FT.FP_NAMES):
        if name in reads:
            fpc[k] = a[p + name][0]
    fpc[FT.FP_ITER] = int(build["recip_iterations"])
    out.update(ffc=ffc, fkc=fkc, fpc=fpc, tw_int=a[p + "trim_w_int"].copy(), tw_der=a[p + "trim_w_der"].copy())
    return out
