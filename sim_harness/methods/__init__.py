"""Gas-source localization methods behind one interface (`base.SourceMethod`): OGS (ours,
rules 'map' and 'info') and the paper's baselines (GP regression, Kernel DM+V and TD Kernel
DM+V/W, Bayesian optimisation of the OGS objective, infotaxis). `make(name, **settings)`
builds one by name; `NAMES` lists them."""

from __future__ import annotations

from collections.abc import Callable

from .base import Readings, Site, SourceMethod, prepare, site_config
from .bayesopt import BayesOptMethod, OGSObjective, minimise
from .gp import GPMethod
from .infotaxis import Infotaxis
from .kernel_dmv import KernelDMV, TDKernelDMVW
from .ogs_method import OGSMethod

_FACTORIES: dict[str, Callable[..., SourceMethod]] = {
    "ogs-map": lambda **kw: OGSMethod(rule="map", **kw),
    "ogs-info": lambda **kw: OGSMethod(rule="info", **kw),
    "gp": GPMethod,
    "kernel-dmv": KernelDMV,
    "td-kernel-dmvw": TDKernelDMVW,
    "infotaxis": Infotaxis,
    **{f"bo-lcb{a:g}": (lambda a=a, **kw: BayesOptMethod(kind="lcb", alpha=a, **kw))
       for a in (0.5, 1.0, 2.0, 3.0)},
    "bo-ei": lambda **kw: BayesOptMethod(kind="ei", **kw),
    "bo-pi": lambda **kw: BayesOptMethod(kind="pi", **kw),
}
NAMES = tuple(_FACTORIES)


def make(name: str, **settings) -> SourceMethod:
    """A method by name (see NAMES) with its settings as keyword arguments."""
    if name not in _FACTORIES:
        raise ValueError(f"unknown method {name!r}; one of {', '.join(NAMES)}")
    return _FACTORIES[name](**settings)


__all__ = ["NAMES", "BayesOptMethod", "GPMethod", "Infotaxis", "KernelDMV", "OGSMethod",
           "OGSObjective", "Readings", "Site", "SourceMethod", "TDKernelDMVW", "make",
           "minimise", "prepare", "site_config"]
