"""Particle crushing: a ball whose stress exceeds its strength is replaced by fragments.

Crushing changes the ball set, so it is an engine operation, not a contact law: a
:class:`Crusher` reads the contact forces the kernels computed in the last step (the
snapshot's ``contact_pairs``, ``contact_normal_force``, ``contact_shear_force``,
``wall_contact_force``, ``wall_contact_point``; no contact law is evaluated again), and
replaces every ball over its strength through :meth:`Simulation.replace_balls
<taichi_cbr.engine.simulation.Simulation.replace_balls>`.

Load measure: the octahedral shear stress of the ball's average stress tensor,
``q = sqrt(s_ij s_ij / 3)`` with ``s`` the deviator of ``sigma_ij = (1/V) sum_c sym(f_i^c l_j^c)``
(:func:`ball_stress_tensors`, :func:`octahedral_shear_stress`), as McDowell & de Bono (2013,
Geotechnique 63(11)) compare with the grain strength. For one ball squeezed between two
platens by a force F, q = 2 sqrt(2) F / (pi d^2) = 0.90 F / d^2, so q reaches the strength at
about the force of a single-grain crushing test (sigma = F / d^2); a ball loaded equally from
all sides (q = 0) never breaks.

Strength (McDowell & Bolton 1998, Geotechnique 48(5)): the survival probability of a ball of
diameter d under a stress sigma is ``P_s = exp(-(d / d0)^3 (sigma / sigma0)^m)``, i.e. each
ball's strength is a Weibull variable of modulus m and characteristic value
``sigma_c(d) = sigma0 (d / d0)^(-3/m)`` (37 % of the balls of diameter d survive sigma_c(d)):
smaller balls are stronger. Each ball draws its strength once, when the crusher first sees it
(``sigma_c(d) (-ln U)^(1/m)``, U uniform in (0, 1), from the generator seeded by
``(seed, step)``), and keeps it.

Fragments (``fragment_pattern="tetrahedral4"``, :func:`tetrahedral_fragments`): four equal
spheres of radius ``r_f = R / (1 + sqrt(3/2)) = 0.449 R`` centred on the corners of a regular
tetrahedron at ``r_f sqrt(3/2)`` from the parent's centre, oriented along the cube diagonals
(1,1,1), (1,-1,-1), (-1,1,-1), (-1,-1,1): they touch each other, lie inside the parent (touching
its surface at the four corners' directions) and reach 0.767 R from its centre along x, y and z.
They fill 36.3 % of the parent's volume; each gets a quarter of the parent's mass (density
raised by 1 / (4 (r_f / R)^3) = 2.75), so mass is conserved exactly. They move as the parent
did, as one rigid body (velocity v + omega x a, angular velocity omega): linear momentum is
conserved and no kinetic energy is created (the fragments' own inertia is that of solid
spheres of their density, so the parent's spin is not all carried over). Stiffness, friction
and size class are the parent's; with a size-independent stiffness the critical time step of a
fragment is half its parent's (the automatic time step follows). Balls whose fragments would
be smaller than ``min_fragment_radius_m`` never crush.
"""

from __future__ import annotations

import math
import numbers
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from taichi_cbr.core.declarations import Candidacy, check_declared, declarations, declared
from taichi_cbr.engine import portable_math


# --------------------------------------------------------------------------- parameters
FRAGMENT_PATTERNS = ("tetrahedral4",)
#: fragment radius over parent radius of the tetrahedral pattern: 1 / (1 + sqrt(3/2))
FRAGMENT_RADIUS_RATIO = 1.0 / (1.0 + math.sqrt(1.5))
# corners of a regular tetrahedron on the unit sphere (the cube diagonals)
_TETRAHEDRON = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]]) / math.sqrt(3.0)
_INTEGER_FIELDS = ("check_interval_steps", "seed")


@dataclass(frozen=True)
class CrushingConfig:
    """Settings of particle crushing (module docstring). Every field is declared with its unit,
    allowed values and stage (:mod:`taichi_cbr.core.declarations`; listed by
    ``declarations(CrushingConfig)``); a value out of range is a ValueError naming the field and
    the range. The fields are not registered in :mod:`taichi_cbr.lab.registry` (``--set`` does not
    route them; ``taichi-cbr run`` takes ``--crushing-sigma0`` and ``--crushing-weibull-m``).

    sigma0_Pa: the default (20 MPa at 10 mm) is of the order of the tensile strength of rock
        grains; it is not calibrated.
    check_interval_steps: a check reads the contact forces (about 13 field copies) and computes
        the stresses in numpy; measured on the tiny single-9.5 specimen (312 balls, 2 loaded
        cores) 3-12 ms, the time of about 100-250 of its steps. A check that crushes also takes
        a snapshot, replaces the balls and rebuilds the neighbour list at the next step: 21-29
        ms (the first check and the first crushing of a process about 0.3 s: Taichi compiles
        its copy kernels). At the default 500 the checks took 0.9-1.4 s of 13-26 s penetrations.
    """

    sigma0_Pa: float = declared(20e6, unit="Pa", stage="penetration", low=0.0, low_open=True, high=1e10,
                                doc="characteristic strength of balls of the reference diameter (37 % survive it)",
                                candidate=Candidacy("crushing", "particle crushing", (1e6, 3e6, 1e7), 5e5, 2e7,
                                                    "penetration", log=True, two_sided=False, default=True,
                                                    signature={"late_curvature": -1, "load_drops": 1,
                                                               "ratio_5_2.5": -1}))
    weibull_modulus: float = declared(3.0, unit="-", stage="penetration", low=0.5, high=50.0,
                                      doc="Weibull modulus m: the smaller, the wider the scatter of the strengths "
                                          "and the stronger the size effect sigma_c ~ d^(-3/m)",
                                      # which way more crushing goes depends on the stresses against sigma0: two-sided
                                      candidate=Candidacy("crushing_m", "scatter of the grain strengths (Weibull m)",
                                                          (1.5, 6.0), 1.0, 12.0, "penetration", log=True,
                                                          signature={"load_drops": 1, "late_curvature": -1}))
    reference_diameter_m: float = declared(0.01, unit="m", stage="penetration", low=0.0, low_open=True, high=1.0,
                                           doc="diameter d0 that sigma0 refers to")
    check_interval_steps: int = declared(500, unit="steps", stage="penetration", low=1, high=1e7,
                                         doc="steps between two checks (an integer); a ball breaks at the first "
                                             "check after its stress passed its strength")
    fragment_pattern: str = declared("tetrahedral4", unit="", stage="penetration", choices=FRAGMENT_PATTERNS,
                                     doc="fragments of a crushed ball (module docstring)")
    min_fragment_radius_m: float = declared(1e-3, unit="m", stage="penetration", low=0.0, high=1.0,
                                            doc="a ball of radius R crushes only if FRAGMENT_RADIUS_RATIO x R "
                                                "is at least this")
    seed: int = declared(1, unit="-", stage="penetration", low=0, high=2.0**63 - 1,
                         doc="seed of the strengths (an integer)")

    def __post_init__(self) -> None:
        spec = declarations(self)
        for name in _INTEGER_FIELDS:
            value = getattr(self, name)
            whole = not isinstance(value, bool) and (isinstance(value, numbers.Integral)
                                                     or (isinstance(value, float) and value.is_integer()))
            try:
                whole = whole and spec[name].check(name, float(value)) is not None
            except ValueError:
                whole = False
            if not whole:
                raise ValueError(f"{name} must be an integer in {spec[name].allowed()}, got {value!r}")
            object.__setattr__(self, name, int(value))
        check_declared(self)
        for name in _INTEGER_FIELDS:  # check_declared stores numbers as floats
            object.__setattr__(self, name, int(getattr(self, name)))

    def to_dict(self) -> dict:
        return asdict(self)


# --------------------------------------------------------------------------- strength
def characteristic_strength(diameter_m, config: CrushingConfig) -> np.ndarray:
    """sigma_c(d) = sigma0 (d / d0)^(-3/m) [Pa]: the stress 37 % of the balls of diameter d [m]
    survive (McDowell & Bolton 1998, eq. for the Weibull size effect at constant P_s)."""
    d = np.asarray(diameter_m, dtype=np.float64)
    return config.sigma0_Pa * portable_math.power(d / config.reference_diameter_m, -3.0 / config.weibull_modulus)


def draw_strengths(radius_m, config: CrushingConfig, rng: np.random.Generator) -> np.ndarray:
    """Strength [Pa] of balls of these radii [m]: Weibull variables sigma_c(d) (-ln U)^(1/m), so
    that P(strength > sigma) = exp(-(d / d0)^3 (sigma / sigma0)^m) (McDowell & Bolton 1998);
    infinite for balls whose fragments would be below ``min_fragment_radius_m``."""
    r = np.asarray(radius_m, dtype=np.float64).reshape(-1)
    u = rng.random(len(r))
    u = np.where(u > 0.0, u, np.finfo(float).tiny)  # random() is in [0, 1): -ln 0 would be infinite
    strength = characteristic_strength(2.0 * r, config) * portable_math.power(-portable_math.log(u),
                                                                              1.0 / config.weibull_modulus)
    return np.where(FRAGMENT_RADIUS_RATIO * r >= config.min_fragment_radius_m, strength, np.inf)


# --------------------------------------------------------------------------- load measure
def ball_stress_tensors(snap: dict) -> np.ndarray:
    """Average stress tensor of every ball [Pa], shape (N, 3, 3), from a snapshot's contact forces.

    sigma_ij = (1/V) sum_c sym(f_i^c l_j^c) (Love-Weber; the average stress inside a ball in
    equilibrium), V = 4/3 pi r^3, f^c the force of contact c on the ball (normal + shear, as the
    kernels computed it in the last step), l^c the vector from the ball's centre to the contact
    point: for a ball pair (r - overlap/2) n towards the partner (the kernels' contact point at
    the middle of the overlap, from the snapshot's positions), for a wall the contact point the
    kernel found. Tension positive: a compressed ball has negative principal stresses. Pairs
    without a normal force (not touching in the last step) do not count.
    """
    pos = np.asarray(snap["ball_position"], dtype=np.float64)
    r = np.asarray(snap["ball_radius"], dtype=np.float64)
    n = len(r)
    total = np.zeros((n, 3, 3))
    pairs = np.asarray(snap["contact_pairs"], dtype=np.int64).reshape(-1, 2)
    if len(pairs):
        normal = np.asarray(snap["contact_normal_force"], dtype=np.float64).reshape(-1, 3)
        shear = np.asarray(snap["contact_shear_force"], dtype=np.float64).reshape(-1, 3)
        touching = np.any(normal != 0.0, axis=1)
        i, j = pairs[touching, 0], pairs[touching, 1]
        f = normal[touching] + shear[touching]  # on ball i; -f on ball j
        d = pos[j] - pos[i]
        dist = np.linalg.norm(d, axis=1)
        nrm = d / dist[:, None]
        overlap = r[i] + r[j] - dist
        arm_i = (r[i] - 0.5 * overlap)[:, None] * nrm
        arm_j = -(r[j] - 0.5 * overlap)[:, None] * nrm
        np.add.at(total, i, f[:, :, None] * arm_i[:, None, :])
        np.add.at(total, j, -f[:, :, None] * arm_j[:, None, :])
    wall_force = np.asarray(snap["wall_contact_force"], dtype=np.float64).reshape(n, -1, 3)
    wall_point = np.asarray(snap["wall_contact_point"], dtype=np.float64).reshape(n, -1, 3)
    touching = np.any(wall_force != 0.0, axis=2, keepdims=True)
    arm = np.where(touching, wall_point - pos[:, None, :], 0.0)
    total += np.einsum("nba,nbc->nac", wall_force, arm)
    volume = 4.0 / 3.0 * math.pi * portable_math.cube(r)
    return 0.5 * (total + np.transpose(total, (0, 2, 1))) / volume[:, None, None]


def octahedral_shear_stress(stress) -> np.ndarray:
    """tau_oct = (1/3) sqrt((s1 - s2)^2 + (s2 - s3)^2 + (s3 - s1)^2) = sqrt(s_ij s_ij / 3) [Pa]
    of stress tensors (..., 3, 3) [Pa], s the deviator (McDowell & de Bono 2013's q)."""
    sigma = np.asarray(stress, dtype=np.float64)
    mean = np.trace(sigma, axis1=-2, axis2=-1) / 3.0
    dev = sigma - mean[..., None, None] * np.eye(3)
    return np.sqrt(np.einsum("...ij,...ij->...", dev, dev) / 3.0)


# --------------------------------------------------------------------------- fragments
def tetrahedral_fragments(snap: dict, ids) -> tuple[dict, np.ndarray]:
    """Four fragments per ball ``ids`` of ``snap`` (module docstring); returns (new balls as a
    dict of snapshot keys, the parent id of each fragment). Fragment k of a parent at x with
    velocity v, angular velocity w, radius R and mass m: centre x + a_k, a_k = r_f sqrt(3/2) e_k
    (e_k the tetrahedron's corners), radius r_f = FRAGMENT_RADIUS_RATIO R, mass m / 4, inertia
    2/5 (m / 4) r_f^2, velocity v + w x a_k, angular velocity w."""
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    parents = np.repeat(ids, 4)
    get = lambda key: np.asarray(snap[key])[parents]  # noqa: E731
    r_f = FRAGMENT_RADIUS_RATIO * get("ball_radius")
    offset = (r_f * math.sqrt(1.5))[:, None] * np.tile(_TETRAHEDRON, (len(ids), 1))
    omega = get("ball_angular_velocity").astype(np.float64)
    mass = get("ball_mass") * 0.25
    new = {
        "ball_position": get("ball_position") + offset,
        "ball_velocity": get("ball_velocity") + np.cross(omega, offset),
        "ball_angular_velocity": omega,
        "ball_radius": r_f,
        "ball_mass": mass,
        "ball_inertia": 0.4 * mass * r_f * r_f,
        "ball_kn": get("ball_kn"), "ball_ks": get("ball_ks"), "ball_friction": get("ball_friction"),
        "ball_class": get("ball_class"),
    }
    return new, parents


FRAGMENTERS = {"tetrahedral4": tetrahedral_fragments}


# --------------------------------------------------------------------------- the operation
@dataclass
class CrushEvent:
    """One check: the step and time after which it ran, the balls it crushed (their ids before
    the check, stress and strength [Pa]), the renumbering (None if nothing crushed) and its
    wall time [s] (reading the contact forces, the stresses and, if any ball crushed, the
    snapshot and the replacement)."""

    step: int
    time_s: float
    crushed_ids: np.ndarray
    stress_Pa: np.ndarray
    strength_Pa: np.ndarray
    renumbering: object = None
    wall_s: float = 0.0

    @property
    def crushed(self) -> int:
        return int(len(self.crushed_ids))


@dataclass
class Crusher:
    """Crushes the balls of a simulation (module docstring) at :meth:`check`.

    ``strengths_Pa``: strength of each ball by stable id (grown for balls it has not seen, which
    draw theirs at the next check; carried through every renumbering it makes). ``events``: the
    checks that crushed balls. Balls must not be removed by other code between checks.

    A crushing replaces balls through :meth:`Simulation.replace_balls`, which keeps a kernel servo
    set with its state (:meth:`Simulation.restore`): a servo-driven wall (a dead-weight
    surcharge) goes on loading the specimen through every crushing event.
    """

    config: CrushingConfig
    strengths_Pa: np.ndarray = field(default_factory=lambda: np.zeros(0))
    events: list = field(default_factory=list)
    checks: int = 0
    crushed_total: int = 0
    wall_s: float = 0.0

    def steps_to_next_check(self, sim) -> int:
        """Steps from ``sim``'s step count to the next multiple of check_interval_steps (>= 1)."""
        every = int(self.config.check_interval_steps)
        return every - sim.step_count % every

    def due(self, sim) -> bool:
        """Whether ``sim``'s step count is a multiple of check_interval_steps."""
        return sim.step_count % int(self.config.check_interval_steps) == 0

    def check(self, sim) -> CrushEvent:
        """Crush every ball of ``sim`` whose octahedral shear stress in the last step is above
        its strength; returns the event (kept in ``events`` if it crushed any)."""
        started = time.perf_counter()
        forces = sim.contact_forces()
        radius = np.asarray(forces["ball_radius"])
        n = len(radius)
        if n < len(self.strengths_Pa):
            raise RuntimeError(f"the simulation holds {n} balls, fewer than the {len(self.strengths_Pa)} this crusher "
                               f"knows: balls were removed outside it")
        rng = np.random.default_rng([int(self.config.seed), int(sim.step_count)])
        if n > len(self.strengths_Pa):
            self.strengths_Pa = np.concatenate([self.strengths_Pa,
                                                draw_strengths(radius[len(self.strengths_Pa):], self.config, rng)])
        stress = octahedral_shear_stress(ball_stress_tensors(forces))
        over = np.flatnonzero(stress > self.strengths_Pa)
        event = CrushEvent(sim.step_count, sim.time_s, over, stress[over], self.strengths_Pa[over])
        if over.size:
            snap = sim.snapshot()  # the whole state, to edit
            new, parents = FRAGMENTERS[self.config.fragment_pattern](snap, over)
            renumbering = sim.replace_balls(over, new, parents=parents, snapshot=snap)
            self.strengths_Pa = renumbering.carry(self.strengths_Pa,
                                                  draw_strengths(new["ball_radius"], self.config, rng))
            event.renumbering = renumbering
            self.events.append(event)
            self.crushed_total += over.size
        event.wall_s = time.perf_counter() - started
        self.checks += 1
        self.wall_s += event.wall_s
        return event

    def run(self, sim, n_steps: int) -> list:
        """Advance ``sim`` by ``n_steps`` steps, checking whenever the step count is a multiple of
        check_interval_steps; returns the events of this run that crushed balls."""
        first = len(self.events)
        left = int(n_steps)
        while left > 0:
            k = min(self.steps_to_next_check(sim), left)
            sim.run(k)
            left -= k
            if self.due(sim):
                self.check(sim)
        return self.events[first:]

    def summary(self) -> dict:
        """Counts for a result file: the config, checks, balls crushed, events and wall time [s]."""
        return {"config": self.config.to_dict(), "checks": self.checks, "crushed_balls": self.crushed_total,
                "crushing_events": len(self.events), "wall_s": self.wall_s}
