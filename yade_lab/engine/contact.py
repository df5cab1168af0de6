"""Material card -> YADE materials, contact functors and bonds.

The card's "linear" contact model is YADE's cohesive-frictional law
(CohFrictMat + Ip2_CohFrictMat_CohFrictMat_CohFrictPhys + Law2_ScGeom6D_CohFrictPhys_CohesionMoment).
Mapping for a contact between spheres of radii R1, R2 (see docs/material-cards.md):

- ``young = stiffness / R``: Ip2 sets kn = 2 E1 R1 E2 R2 / (E1 R1 + E2 R2), which is the card's
  k_n exactly for equal spheres (R = the card's diameter / 2). For a size spread each sphere gets
  E = k / R_i, so kn = k for every pair as in PFC's linear model.
- ``poisson = stiffness_ratio`` (Ip2 reads it as ks/kn).
- ``frictionAngle = atan(friction)``.
- rolling resistance (PFC rolling-resistance linear model, M_max = mu_r * Rbar * Fn with
  Rbar = R1 R2 / (R1 + R2), k_r = k_s Rbar^2): ``momentRotationLaw=True``, ``etaRoll = mu_r * Rbar / R``
  (YADE's max rolling moment is etaRoll * R * Fn; mu_r / 2 for equal spheres) and
  ``alphaKr = Rbar^2 / R^2`` (YADE's k_r = alphaKr * k_s * R^2; 1/4 for equal spheres), no twisting
  resistance (``alphaKtw = 0``), ``always_use_moment_law=True`` and ``useIncrementalForm=True``
  (the total form does not reproduce irreversible rolling).
- parallel bond of strength sigma_c (tensile = cohesive, as the paper assumes) on a bond disk of
  radius R: YADE's adhesion force is cohesion * min(R)^2, so ``normalCohesion = shearCohesion = pi * sigma_c``
  gives the PFC bond force sigma_c * pi R^2. YADE has no separate bond stiffness: the card's
  bond_stiffness kb (Pa/m) is honoured by adding kb * pi R^2 to kn and ks of every bonded contact
  when bonds form, with the reference overlap shifted so the bond starts unloaded (total normal force
  k * pen + kb * A * (pen - pen0), PFC's parallel bond), and removing both again when the lab sees the
  bond broken (checked every ``bond_check_records`` samples of the curve, see ``BondBook``). YADE breaks the bond on the
  total contact force (tension > normalAdhesion, or shear > shearAdhesion + Fn tan(phi)), PFC on the
  bond's own stresses; the shear force carried by the bond is not removed at breakage but capped by
  Coulomb friction in the next step. Bond bending and twisting resistance of PFC's parallel bond is not modelled.
"""
from __future__ import annotations

import math

import numpy as np

from . import load_yade


def radius_of(card) -> float:
    return 0.5 * float(card["diameter"])


def particle_density(card, solid_fraction: float | None = None) -> float:
    """Particle density (kg/m3): the card's ``density``, or ``bulk_density / solid_fraction``."""
    if card.get("density"):
        return float(card["density"])
    if solid_fraction is None:
        raise ValueError("bulk_density needs the specimen's solid fraction to give a particle density")
    return float(card["bulk_density"]) / solid_fraction


def make_particle_material(card, density: float, radius: float, label="grains", friction=None):
    """A CohFrictMat for spheres of mean radius ``radius`` (m)."""
    Y = load_yade()
    mu = card["friction"] if friction is None else friction
    rolling = card.get("rolling_resistance", 0.0) > 0
    kw = dict(young=card["stiffness"] / radius, poisson=card["stiffness_ratio"], density=density,
              frictionAngle=math.atan(mu), label=label, isCohesive=card.has_bonds,
              normalCohesion=math.pi * card["bond_strength"] if card.has_bonds else 0.0,
              shearCohesion=math.pi * card["bond_strength"] if card.has_bonds else 0.0,
              momentRotationLaw=rolling, fragile=True)
    if rolling:
        # equal spheres: Rbar = R/2 -> etaRoll = mu_r / 2, alphaKr = 1/4
        kw.update(etaRoll=0.5 * card["rolling_resistance"], alphaKr=0.25, alphaKtw=0.0, etaTwist=-1.0)
    return Y.CohFrictMat(**kw)


def make_wall_material(card, label="walls"):
    Y = load_yade()
    r = radius_of(card)
    return Y.CohFrictMat(young=card["stiffness"] / r, poisson=card["stiffness_ratio"], density=1000.0,
                         frictionAngle=math.atan(card["wall_friction"]), label=label, isCohesive=False,
                         normalCohesion=0.0, shearCohesion=0.0, momentRotationLaw=False)


def interaction_loop(card, extra_geoms=()):
    """The InteractionLoop of the card's contact law (labelled ``ip2`` and ``law``).

    The sphere-sphere functor gets ``updateRotations=False`` (the box and facet functors have no such switch):
    the law's incremental form (``useIncrementalForm``) takes the bending and twisting increments from the
    relative angular velocity (``getRelAngVel``), never from the total relative rotation that ScGeom6D would
    otherwise precompute for each contact at every step (a quaternion product and an angle-axis conversion,
    CohesiveFrictionalContactLaw.cpp / ScGeom.cpp, YADE 2023.02a). Measured on a compressed rockfill box (8,317
    spheres, 23,588 contacts, rolling resistance, 300 steps, A B B A, ``scripts/rotations_ab.py``):
    InteractionLoop 7.0 -> 5.1 s, the step 1.35x faster, positions and angular velocities bitwise the same
    (docs/material-cards.md; ``tests/test_engine_common.py``)."""
    Y = load_yade()
    ip2 = Y.Ip2_CohFrictMat_CohFrictMat_CohFrictPhys(label="ip2")
    law = Y.Law2_ScGeom6D_CohFrictPhys_CohesionMoment(label="law",
                                                      always_use_moment_law=card.has_rolling_resistance,
                                                      useIncrementalForm=True)
    geoms = [Y.Ig2_Sphere_Sphere_ScGeom6D(updateRotations=False), Y.Ig2_Box_Sphere_ScGeom6D(), *extra_geoms]
    return Y.InteractionLoop(geoms, [ip2], [law])


def critical_timestep(card, density: float, radius_min: float, bonded: bool = False) -> float:
    """sqrt(m_min / k_max) (s): the time scale of the stiffest single contact on the lightest sphere."""
    k = card["stiffness"] * max(1.0, card["stiffness_ratio"])
    if bonded and card.has_bonds:
        k += bond_stiffness_per_contact(card, radius_min)
    m = 4.0 / 3.0 * math.pi * radius_min ** 3 * density
    return math.sqrt(m / k)


def bond_stiffness_per_contact(card, radius: float) -> float:
    """kb * pi R^2 (N/m): the parallel bond's normal (= shear) stiffness on a bond disk of radius R."""
    return card["bond_stiffness"] * math.pi * radius ** 2


class BondBook:
    """Forms bonds on existing contacts and keeps the count of intact ones.

    ``form()`` bonds every sphere-sphere contact in place (YADE keeps its current force) and adds the
    bond stiffness; ``update()`` finds bonds broken since the last call, removes their extra stiffness
    and returns the number of intact bonds.
    """

    def __init__(self, card, n_walls: int):
        self.card = card
        self.n_walls = n_walls
        self.pairs = []
        self.extra = {}
        self.formed = 0

    def form(self):
        Y = load_yade()
        O = Y.O
        if not self.card.has_bonds:
            return 0
        ip2 = find_functor("ip2")
        ip2.setCohesionNow = True
        O.step()
        pairs = []
        for i in O.interactions:
            if not i.isReal or i.id1 < self.n_walls or i.id2 < self.n_walls:
                continue
            if not i.phys.cohesionBroken:
                r = min(O.bodies[i.id1].shape.radius, O.bodies[i.id2].shape.radius)
                dk = bond_stiffness_per_contact(self.card, r)
                # the bond starts unloaded, as PFC's parallel bond: raise kn and shift the reference overlap
                # so that Fn = kn_new (pen - unp) = k pen + dk (pen - pen0) equals the force of the moment
                pen = i.geom.penetrationDepth
                kn_new = i.phys.kn + dk
                i.phys.unp = pen * dk / kn_new
                i.phys.kn = kn_new
                i.phys.ks += dk * self.card["stiffness_ratio"]
                pairs.append((i.id1, i.id2))
                self.extra[(i.id1, i.id2)] = dk
        self.pairs = pairs
        self.formed = len(pairs)
        return self.formed

    def update(self) -> int:
        if not self.pairs:
            return 0
        Y = load_yade()
        O = Y.O
        intact = []
        ratio = self.card["stiffness_ratio"]
        for pair in self.pairs:
            i = O.interactions[pair[0], pair[1]] if O.interactions.has(pair[0], pair[1]) else None
            if i is not None and i.isReal and not i.phys.cohesionBroken:
                intact.append(pair)
                continue
            dk = self.extra.pop(pair)
            if i is not None and i.isReal:
                # broken: the bond's force and stiffness vanish, the linear contact k pen remains (as PFC)
                i.phys.kn -= dk
                i.phys.ks -= dk * ratio
                i.phys.unp = 0.0
        self.pairs = intact
        return len(intact)

    def to_state(self) -> dict:
        return {"pairs": [list(pr) for pr in self.pairs], "extra": [[a, b, v] for (a, b), v in self.extra.items()],
                "formed": self.formed}

    @classmethod
    def from_state(cls, card, n_walls, state) -> "BondBook":
        book = cls(card, n_walls)
        book.pairs = [tuple(pr) for pr in state["pairs"]]
        book.extra = {(a, b): v for a, b, v in state["extra"]}
        book.formed = state["formed"]
        return book

    @property
    def intact(self) -> int:
        return len(self.pairs)

    @property
    def broken(self) -> int:
        return self.formed - len(self.pairs)


def find_functor(label):
    """The Ip2 or Law2 functor of the InteractionLoop with this label."""
    Y = load_yade()
    for e in Y.O.engines:
        if isinstance(e, Y.InteractionLoop):
            for f in list(e.physDispatcher.functors) + list(e.lawDispatcher.functors):
                if f.label == label:
                    return f
    raise KeyError(label)


def dyad_geometry(volume: float, aspect_ratio: float) -> tuple[float, float]:
    """Member radius r and centre distance s (m) of a two-sphere clump of solid ``volume`` (m3) and
    length/width ``aspect_ratio`` = (2 r + s) / (2 r): the union volume 2 V_sphere(r) - V_lens(r, s) is
    solved for r (V_lens = pi (4 r + s)(2 r - s)^2 / 12), so the clump keeps the particle's mass."""
    if aspect_ratio <= 1.0 + 1e-12:
        r = (3.0 * volume / (4.0 * math.pi)) ** (1.0 / 3.0)
        return r, 0.0
    k = 2.0 * (aspect_ratio - 1.0)  # s = k r
    unit = 2 * 4.0 / 3.0 * math.pi - (math.pi * (4 + k) * (2 - k) ** 2 / 12.0 if k < 2 else 0.0)
    r = (volume / unit) ** (1.0 / 3.0)
    return r, k * r


def add_dyads(centres, radius_equivalent: float, aspect_ratio: float, material, rng):
    """Add one clump (dyad) per centre with random orientation from ``rng``; returns the clump ids."""
    Y = load_yade()
    vol = 4.0 / 3.0 * math.pi * radius_equivalent ** 3
    r, s = dyad_geometry(vol, aspect_ratio)
    ids = []
    for c in centres:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        a = 0.5 * s * axis
        members = [Y.utils.sphere(tuple(np.asarray(c) + a), r, material=material),
                   Y.utils.sphere(tuple(np.asarray(c) - a), r, material=material)]
        cid = Y.O.bodies.appendClumped(members, discretization=12)[0]
        # YADE integrates the overlapping members on a grid (about 2 % scatter at discretization 12):
        # rescale mass and inertia so every clump has exactly the particle's mass (mass balance)
        clump = Y.O.bodies[cid]
        factor = vol * material.density / clump.state.mass
        clump.state.mass *= factor
        clump.state.inertia = clump.state.inertia * factor
        ids.append(cid)
    return ids
