"""A toy normal law defined in the tests alone: a new contact law is this one file plus its
catalogue line (:data:`LAW`, registered on import).

Softened linear springs: Fn = s kn delta (never tensile), k_n = s kn, k_t = s ks, with the
softening s (``toy_softening``, (0, 1]) read by name in the kernel. No dashpot.
"""

from dataclasses import dataclass

import taichi as ti

from taichi_cbr.contact.base import NormalLaw
from taichi_cbr.core import catalogue
from taichi_cbr.core.declarations import check_declared, declared


@dataclass(frozen=True)
class ToyParameters:
    """Parameters of the toy law."""

    toy_softening: float = declared(0.5, unit="-", stage="both", low=0.0, high=1.0, low_open=True,
                                    doc="s: the toy's springs are s kn and s ks")

    def __post_init__(self):
        check_declared(self)


@ti.func
def toy_normal_force(kn: ti.f64, softening: ti.f64, overlap: ti.f64) -> ti.f64:
    """Fn = s kn delta [N] (kn [N/m], s [-], delta [m])."""
    return ti.max(softening * kn * overlap, 0.0)


@ti.data_oriented
class ToyNormal(NormalLaw):
    """Softened linear springs (module docstring)."""

    name = "toy"
    Parameters = ToyParameters
    kernel_names = ("toy_softening",)

    def kernel_values(self, p: ToyParameters) -> dict:
        return {"toy_softening": p.toy_softening}

    @ti.func
    def normal_force(self, model: ti.template(), overlap, vn, r_eff, m_eff, kn, ks, damping_ratio,
                     wall: ti.template()):
        s = model.value("toy_softening")
        return toy_normal_force(kn, s, overlap), s * kn, s * ks


LAW = catalogue.register(catalogue.Law("toy", "normal", f"{__name__}:ToyNormal", 1.0, "softened linear springs"))
