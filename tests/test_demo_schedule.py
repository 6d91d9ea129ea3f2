"""What `afsmc demo` compiles where on an empty numba cache (issue 15, a cold start): each kernel
in one of its two workers only. The schedule's premises, each checked against numba's own view
(the types it keys specialisations on, the overloads a dispatcher holds)."""

import subprocess
import sys
import textwrap
from pathlib import Path

import numba

from closedloop import step

ROOT = Path(__file__).resolve().parents[1]


def test_can_quant_tables_with_and_without_can_type_alike():
    """A run without CAN quantisation and one with it (the demo's offline afsmc-eq and its lockstep
    check) must hit one compiled loop: numba keys a specialisation on each table's writability
    too, so both sets must be read-only alike (they were not: one run_samples compile more)."""
    off, on = step.can_quant(False), step.can_quant(True)
    assert not off.enabled and on.enabled
    assert numba.typeof(off) == numba.typeof(on)
    assert all(not t.flags.writeable for t in (*off[1:], *on[1:]))


def test_the_ecu_warm_up_compiles_or_loads_no_plant_kernel(tmp_path):
    """The demo compiles a firmware's ECU kernels (demo_warm_ecu) in one worker while the other
    compiles the plant's: the warm-up must leave every plant kernel untouched (none compiled or
    loaded) and the ECU's per-frame call ready (compiled or loaded). In a fresh interpreter, on the float reference
    (the quickest firmware to compile)."""
    code = textwrap.dedent("""
        import numba
        from numba.core.registry import CPUDispatcher
        import plant.model, plant.sensors, closedloop.step
        from afsmc_cli.hil_cmds import demo_warm_ecu
        from hil.nodes import ecu_fast
        demo_warm_ecu("afsmc")
        plant_kernels = [f"{m.__name__}.{n}" for m in (plant.model, plant.sensors, closedloop.step)
                         for n, d in vars(m).items() if isinstance(d, CPUDispatcher) and d.overloads]
        print(plant_kernels, len(ecu_fast.frame_cycle.overloads))
    """)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         env={**__import__("os").environ, "PYTHONPATH": str(ROOT)}, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["[]", "1"]  # (frame_cycle's callees have none when it loads from the cache)


class _RecordingPool:
    def __init__(self):
        self.submitted = []

    def submit(self, fn, *args):
        from afsmc_cli.hil_cmds import _pool_job

        assert fn is _pool_job, fn  # every demo job runs under the workers' interrupt handling
        fn, *args = args
        self.submitted.append((fn.__name__, args[0] if isinstance(args[0], str) else getattr(args[0], "controller")))
        return object()


def test_demo_jobs_start_with_the_heaviest_firmware_beside_the_plant():
    """The submission order (the pool's two workers take jobs first come, first served): the
    fixed-point force firmware's ECU kernels (the one largest compile) and the passive session
    (the plant's kernels) first, then the fixed float-law firmware, the offline runs and the rest."""
    from types import SimpleNamespace

    from afsmc_cli.hil_cmds import _submit_demo_jobs

    names = ["passive", "afsmc", "afsmc-fixed", "afsmc-eq", "afsmc-eq-fixed"]
    cfgs = {n: SimpleNamespace(controller=n) for n in names}
    pool = _RecordingPool()
    off, futures, warms = _submit_demo_jobs(pool, cfgs, cfgs["passive"], True)
    assert pool.submitted == [("demo_warm_ecu", "afsmc-eq-fixed"), ("demo_session", "passive"),
                              ("demo_warm_ecu", "afsmc-fixed"), ("demo_offline", "passive"),
                              ("demo_session", "afsmc"), ("demo_session", "afsmc-fixed"),
                              ("demo_session", "afsmc-eq"), ("demo_session", "afsmc-eq-fixed")]
    assert list(futures) == names and len(warms) == 2 and off is not None
    # Without the fixed-point model (the demo's fallback): no warm-up jobs, the same sessions.
    pool = _RecordingPool()
    cfgs = {n: cfgs[n] for n in ("passive", "afsmc", "afsmc-eq")}
    off, futures, warms = _submit_demo_jobs(pool, cfgs, cfgs["passive"], False)
    assert pool.submitted == [("demo_session", "passive"), ("demo_session", "afsmc"), ("demo_session", "afsmc-eq")]
    assert warms == [] and off is None
