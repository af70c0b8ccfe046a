"""With numba switched off (``NMPC_VPC_NO_JIT=1``, as where it is missing) the toolkit
imports and runs its Python paths: every kernel is plain Python then (nmpc_vpc.jit), and
the compiled steps say why they are off."""

from __future__ import annotations

import os
import subprocess
import sys

SCRIPT = """
import numpy as np
import nmpc_vpc as nv
from nmpc_vpc import problems
r = nv.simulate(nv.scenarios.paper_figure8(), solver="daqp", duration=0.5)
assert r.metrics.solve_success_rate == 1.0 and not r.meta["compiled_step"]
ctrl = nv.NMPC(problems.cartpole_swingup(), solver="clarabel", qp_form="structured")
u, info = ctrl.step(np.array([0.0, np.pi, 0.0, 0.0]), 0.0)
assert info.result.success and "numba" in ctrl.compiled_step_reason
from nmpc_vpc.testing import random_qp
qp = random_qp(0, 4, 6, 1)
res = nv.solve(qp, "vpcdnn")  # the network's kernels in plain Python
assert res.success, res.status
print("ok")
"""


def test_the_toolkit_runs_without_numba():
    env = {**os.environ, "NMPC_VPC_NO_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                         env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("ok")
