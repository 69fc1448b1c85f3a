"""Submodels from a validated scene: every section names a registered class of its role."""

from __future__ import annotations

from .core.scene import Scene
from .core.submodel import DomainModel, EnergyModel, FlowModel, Submodel, TransportModel
from .physics import DiffusionModel, FinesTransport, KLaw, PercolationModel, Rheology

#: the role whose names each submodel section (its ``model`` key) accepts
SECTION_ROLES: dict[str, type[Submodel]] = {
    "domain": DomainModel,
    "flow": FlowModel,
    "rheology": Rheology,
    "energy": EnergyModel,
    "segregation": TransportModel,
}


def build_segregation(scene: Scene) -> FinesTransport | None:
    """The fines transport submodel of a scene, or None if the scene has none."""
    seg = dict(scene.data["segregation"])
    if seg.get("model") == "none":
        return None
    mixture = scene.mixture
    k_law = None
    if "k_law" in seg:
        k_law = KLaw.lookup(seg.pop("k_law"))(omega0=mixture.omega0, **seg.pop("k_law_params"))
    seg.pop("k_law_params", None)
    percolation = PercolationModel.lookup(seg.pop("percolation"))(
        mixture=mixture, k_law=k_law, gravity=scene.gravity, **seg.pop("percolation_params")
    )
    diffusion = DiffusionModel.lookup(seg.pop("diffusion"))(mixture=mixture, **seg.pop("diffusion_params"))
    model = SECTION_ROLES["segregation"].lookup(seg.pop("model"))
    return model(percolation=percolation, diffusion=diffusion, **seg)


def build_submodels(scene: Scene) -> list[Submodel]:
    """Only the submodels the scene lists."""
    out: list[Submodel] = []
    rheology = None
    for section in ("domain", "flow", "rheology", "energy"):
        sec = dict(scene.data[section])
        name = sec.pop("model")
        if name == "none":
            continue
        if section == "energy":  # linearised with the rheology's d(eta)/d(theta)
            sec["rheology"] = rheology
        sm = SECTION_ROLES[section].lookup(name)(**sec)
        if section == "rheology":
            rheology = sm
        out.append(sm)
    seg = build_segregation(scene)
    if seg is not None:
        out.append(seg)
    return out
