"""``kind = "pneumatic"``: a soft segment bent and extended by fibre-reinforced pressure chambers
(seed 003, STIFF-FLOP)."""

from __future__ import annotations

from dataclasses import dataclass

from robots.description import KindSpec
from robots.description.common import COMMON_KEYS, RobotBase
from robots.schema import Context, Field, Table, TableList, require

BODY = {
    "length": Field(float, unit="m", check="positive"),
    "outer_radius": Field(float, unit="m", check="positive"),
    "inner_radius": Field(float, required=False, default=0.0, unit="m", check="nonnegative"),
    "youngs_modulus": Field(float, unit="Pa", check="positive"),
    "poisson_ratio": Field(float, required=False, default=0.49, check=(0.0, 0.5)),
    "density": Field(float, unit="kg/m^3", check="positive"),
}

CHAMBER = {
    "angle": Field(float, unit="rad", doc="angular position of the chamber (pair) centre"),
    "radial_position": Field(float, unit="m", check="positive"),
    "inner_radius": Field(float, unit="m", check="positive", doc="radius of the pressurised lumen"),
    "outer_radius": Field(float, unit="m", check="positive", doc="outer radius of the chamber wall"),
    "count": Field(int, required=False, default=1, check="positive", doc="chambers fed together (2 = a pair)"),
    "max_pressure": Field(float, unit="Pa", check="positive"),
}

MATERIAL = {
    "law": Field(str, required=False, default="hooke",
                 choices=("hooke", "neo-hookean-uni", "neo-hookean-nr", "neo-hookean-inf", "gent-uni", "gent-nr",
                          "gent-inf"),
                 doc="chamber pressure -> stretch law (seed 003 eqs. 4-13, Appendix 1)"),
    "gent_lambda_m": Field(float, required=False, default=9.8, check=(1.01, 1000.0),
                           doc="Gent limiting stretch (J_m + 3 = lambda_m^2 + 2/lambda_m)"),
    "braid_angle": Field(float, required=False, default=1.5707963267948966, unit="rad",
                         check=(1e-3, 1.5707963268), doc="fibre angle of the INF laws; 90 deg = NR"),
}

MODEL = {
    "sections": Field(int, required=False, default=100, check=(1, 5000),
                      doc="number of discrete VC sections"),
}

SCHEMA = {
    **COMMON_KEYS,
    "body": Table(BODY),
    "chambers": TableList(CHAMBER, required=True, min_items=1),
    "material": Table(MATERIAL, required=False),
    "model": Table(MODEL, required=False),
}


@dataclass(frozen=True)
class Chamber:
    angle: float
    radial_position: float
    inner_radius: float
    outer_radius: float
    count: int
    max_pressure: float


@dataclass(frozen=True)
class PneumaticRobot(RobotBase):
    body: dict = None  # type: ignore[assignment]
    chambers: tuple[Chamber, ...] = ()
    material: dict = None  # type: ignore[assignment]
    model: dict = None  # type: ignore[assignment]

    @property
    def length(self) -> float:
        return self.body["length"]


def _build(data: dict, ctx: Context) -> PneumaticRobot:
    body = data["body"]
    require(body["inner_radius"] < body["outer_radius"], Context(ctx.source, ["body"]), "inner_radius",
            f"got {body['inner_radius']}, must be smaller than outer_radius ({body['outer_radius']} m)")
    chambers = []
    for i, c in enumerate(data["chambers"]):
        cctx = Context(ctx.source, [f"chambers[{i}]"])
        require(c["inner_radius"] < c["outer_radius"], cctx, "inner_radius",
                f"got {c['inner_radius']}, must be smaller than outer_radius ({c['outer_radius']} m)")
        require(c["radial_position"] + c["outer_radius"] <= body["outer_radius"] + 1e-12, cctx,
                "radial_position", "chamber wall reaches outside the body (radial_position + outer_radius "
                f"= {c['radial_position'] + c['outer_radius']:.4g} m > body outer_radius {body['outer_radius']} m)")
        require(c["radial_position"] - c["outer_radius"] >= body["inner_radius"] - 1e-12, cctx, "radial_position",
                "chamber wall reaches into the central lumen (radial_position - outer_radius = "
                f"{c['radial_position'] - c['outer_radius']:.4g} m < body inner_radius {body['inner_radius']} m)")
        chambers.append(Chamber(**c))
    return PneumaticRobot(
        name=data["name"], kind=data["kind"], description=data["description"], source=data["source"],
        gravity=tuple(data["gravity"]), raw=data, body=body, chambers=tuple(chambers),
        material=data["material"], model=data["model"],
    )


KIND = KindSpec("pneumatic", SCHEMA, _build, "soft segment actuated by fibre-reinforced pressure chambers")
