"""One exception hierarchy for the whole library.

Every error a user can trigger derives from :class:`LcpBasalError`, and each message names the
offending value, the valid range or choices, and the fix.
"""

from __future__ import annotations


class LcpBasalError(Exception):
    """Base class of every error raised on purpose by lcp_basal."""


class SceneError(LcpBasalError, ValueError):
    """A scene (TOML file, dictionary or Python object) is malformed or physically ill-posed."""


class ProblemDataError(LcpBasalError, ValueError):
    """Problem data handed to the generic API are malformed: NaN or inf where a number is
    needed, wrong shapes, ``lb > ub``, a vector that would have to be broadcast."""


class SettingError(LcpBasalError, ValueError):
    """A solver or formulation setting is out of its valid range (the message names the
    setting, the value, the range and the fix)."""


class UnsupportedProblem(LcpBasalError, TypeError):
    """A solver was handed a problem class it does not accept."""


class SolverUnavailable(LcpBasalError, ImportError):
    """A solver's optional backend is not installed."""


class PluginError(LcpBasalError, LookupError):
    """A formulation or solver name is unknown, or a plugin is broken."""


class ConvergenceError(LcpBasalError, RuntimeError):
    """A time step could not be solved.

    Attributes
    ----------
    partial : lcp_basal.result.Result or None
        The result up to the last successful step, so that the work done is not lost.
    diagnostics : dict
        What the solver reported for the failing step (status, iterations, residual, ...).
    """

    def __init__(self, message: str, partial=None, diagnostics: dict | None = None):
        super().__init__(message)
        self.partial = partial
        self.diagnostics = dict(diagnostics or {})


class OutputError(LcpBasalError, OSError):
    """The output directory cannot be used: an existing file, a path under a file, a place that
    cannot be written, an earlier result that would be replaced without ``force``, or another
    run writing there. Raised before the first step, so no work is lost."""


class Interrupted(LcpBasalError):
    """The run was stopped by SIGINT or SIGTERM at the end of a step.

    Raised by :func:`lcp_basal.simulate` when it was asked to handle the signals
    (``handle_signals=True``, as ``lcp-basal run`` does).

    Attributes
    ----------
    partial : lcp_basal.result.Result or None
        The result up to the last completed step (``complete`` is False; with ``out=`` it is
        already on disk, at ``partial.path``).
    signal : signal.Signals or None
        The signal that stopped the run (the exit status of ``lcp-basal run`` is 128 + it:
        130 for SIGINT, 143 for SIGTERM).
    """

    def __init__(self, message: str, partial=None, signal=None):
        super().__init__(message)
        self.partial = partial
        self.signal = signal


class LcpBasalWarning(UserWarning):
    """Base class of every warning issued by lcp_basal."""


class ValidityWarning(LcpBasalWarning):
    """A formulation is used outside the range where its approximation holds (e.g. the lagged
    coefficients of ``moving_grid_linear`` when the step is much longer than the viscous
    time); the answer may be wrong by more than the solver's tolerance."""


class PluginWarning(LcpBasalWarning):
    """A plugin is broken or two installed plugins register the same name."""


class IdentifiabilityWarning(LcpBasalWarning):
    """A fitted parameter (or combination) is not determined by the data
    (:func:`lcp_basal.fit`): its estimate is not a confident one."""
