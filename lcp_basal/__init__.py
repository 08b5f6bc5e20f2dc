"""lcp_basal: granular surface flows over fragile and brittle erodible beds (Capart 2023).

Each implicit time step of the depth-resolved mu(I) column is a complementarity problem in
(u, e, d); formulations pose it, interchangeable solvers solve it. ``import lcp_basal`` imports
no optional solver backend (casadi, osqp, cvxpy are imported only by the solvers that use them).

>>> import lcp_basal
>>> result = lcp_basal.simulate("parez-brittle-start", t_end=1.0)   # doctest: +SKIP
"""

from . import physics
from .api import solve, solve_lcp, solve_mcp, solve_mlcp, solve_qp
from .errors import (ConvergenceError, Interrupted, LcpBasalError, LcpBasalWarning,
                     OutputError, PluginError, ProblemDataError, SceneError, SettingError,
                     SolverUnavailable, UnsupportedProblem, ValidityWarning,
                     IdentifiabilityWarning)
from .problems import LCP, MCP, MLCP, QP, LinearMCP, ParametricMCP
from .result import Result
from .scene import (Bed, Floor, Grains, InitialState, Protocol, RunSettings, Scene, Walls,
                    builtin_scene, builtin_scene_names, get_scene, load_scene, scene_from_dict)
from .simulate import simulate
from .batch import simulate_batch
from .sweep import sweep
from .fit import fit, read_observations
from .siconos import SiconosFormatError, read_siconos
from .solvers import Solution, Status

__version__ = "0.1.0"

__all__ = [
    "physics", "simulate", "simulate_batch", "sweep", "fit", "read_observations", "IdentifiabilityWarning",
    "Result", "Scene", "Grains", "Bed", "Walls", "Floor", "Protocol",
    "InitialState", "RunSettings", "load_scene", "scene_from_dict", "builtin_scene",
    "builtin_scene_names", "get_scene", "LcpBasalError", "SceneError", "UnsupportedProblem",
    "SolverUnavailable", "PluginError", "ConvergenceError", "Interrupted", "OutputError",
    "ProblemDataError", "SettingError", "LcpBasalWarning", "ValidityWarning", "__version__",
    "solve", "solve_lcp", "solve_mlcp", "solve_mcp", "solve_qp", "read_siconos",
    "SiconosFormatError", "LCP", "MLCP", "MCP", "LinearMCP", "ParametricMCP", "QP", "Solution",
    "Status",
]
