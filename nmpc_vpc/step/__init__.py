"""The control step: what one call of :meth:`nmpc_vpc.NMPC.step` does (docs/formulation.md §5).

- :mod:`.layout`: the flat arrays of a step, declared once;
- :mod:`.memory`: :class:`StepMemory`, the state between steps;
- :mod:`.core`: the pieces of a step (plan shift, warm-start shift, prediction, commit,
  the formulation's input map), each written once;
- :mod:`.policy`: :class:`FallbackPolicy`, what the plant gets when a QP is not solved;
- :mod:`.info`: :class:`StepInfo`, what a step reports;
- :mod:`.python_step`: :class:`PythonStep`, the readable reference;
- :mod:`.compiled`: :class:`CompiledStep`, the same functions in one kernel call;
- :mod:`.stage` and :mod:`.stages`: the solvers that run inside the compiled step.
"""

from .compiled import CompiledStep, load_step_kernel, unsupported_reason
from .core import formulation_input
from .info import StepInfo
from .layout import FLAG_PLAN, PLAN_AS_IS, PLAN_NONE, PLAN_SHIFT
from .memory import StepMemory
from .policy import FallbackPolicy
from .python_step import PythonStep
from .stage import SetupFailed, Stage
from .stages import STAGES
from .stages import stage_class as load_stage

__all__ = ["FLAG_PLAN", "PLAN_AS_IS", "PLAN_NONE", "PLAN_SHIFT", "STAGES", "CompiledStep",
           "FallbackPolicy", "PythonStep", "SetupFailed", "Stage", "StepInfo", "StepMemory",
           "formulation_input", "load_stage", "load_step_kernel", "unsupported_reason"]
