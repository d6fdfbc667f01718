"""Leg-scaled MuJoCo robots: the morphology variants of the benchmark.

A variant is the stock Gymnasium model with every leg segment below the hip scaled by the
leg scale ``s`` (the morphology descriptor m, exposed as ``env.unwrapped.leg_scale``).

**Geometry.** The stock XML is edited with :mod:`xml.etree`. Inside each hip body
(:data:`HIP_BODIES`) every child body ``pos``, joint and site ``pos``, geom ``fromto`` (or geom
``pos`` and a capsule's half-length ``size[1]``) is multiplied by ``s``; the hip's own ``pos``,
every radius, axis, orientation and joint range stay. Every limb point relative to the hip then
scales by exactly ``s`` in any pose, so the limbs stay joined. Masses follow the geometry
(``inertiafromgeom`` with the stock density), except HalfCheetah, whose stock XML fixes the
total mass with ``settotalmass="14"``.

**Total mass.** MuJoCo deprecated the ``settotalmass`` compiler attribute, which scales every
body's mass and inertia by ``total / (mass from the densities)`` after compiling. The generated
XML (for HalfCheetah at every scale, 1.0 included) drops the attribute and sets the default
geom density to the stock density times that factor (:func:`replace_settotalmass`): the same
masses and inertias (to rounding), compiled without MuJoCo's deprecation warning.

**Spawn height.** The root body is moved up or down so that the lowest point of the robot at
the stock initial pose has the stock clearance above the floor (neither inside it nor
dropping): Hopper and Walker2d torso z 1.25 becomes 0.30 + 0.95 s, HalfCheetah 0.70 becomes
0.70 + 0.58 (s - 1), Ant needs none (its legs are horizontal in the initial pose). A slide
``rootz`` joint with a ``ref`` (Hopper, Walker2d) moves its ``ref`` by the same amount, so
``qpos[1]`` (an observation and the healthy-z input) is still the torso height.

**Healthy-z bounds (decision).** The torso-height bounds are geometry, so their defaults
follow the legs by the map that takes the stock body to the scaled one, ``z -> c + s (z - c)``,
with ``c`` the part of the standing height that is not leg (:data:`UNSCALED_HEIGHT`):

* Hopper, Walker2d (``c = 0.30``: torso half-length, foot radius, clearance): both bounds.
  Hopper's 0.7 floor becomes 0.30 + 0.40 s (0.62 / 0.78), Walker2d's (0.8, 2.0) becomes
  (0.30 + 0.50 s, 0.30 + 1.70 s). Without it a 0.5 Walker2d spawns below its floor.
* Ant (``c = 0``: the hips are at torso height, the standing height is all leg): the 0.2 floor
  (the unscaled torso sphere on the ground) is kept; the 1.0 ceiling is raised to ``s`` for
  longer legs (1.2 on LongLeg) and never lowered, because the spawn height 0.75 +- 0.1 is not
  scaled. Measured, 100 random-action episodes each (seeds 1000-1099), share of episodes
  ended on the ceiling within 20 / 50 steps: stock Ant 6% / 35%; LongLeg with the stock
  ceiling 38% / 85%, with 1.2 15% / 29%; ShortLeg with 1.0 1% / 11%, with a lowered ceiling
  (0.9) 6% / 18%.
* HalfCheetah has no bounds.

Pass ``healthy_z_range=...`` for any other bound.

**Leg scale range.** :data:`LEG_SCALE_RANGE`: [0.5, 1.5], for Ant [0.5, 1.2]. Checked for
every robot and version: the model compiles, starts with the stock clearance above the floor,
and with zero action stays healthy as long as the stock body does (Hopper ~200 steps, Walker2d
~100, Ant and HalfCheetah 1000). Ant's stock initial pose has its ankles at 0, outside their
range (30-70 degrees); the joint limit snaps the legs down, and longer legs launch the torso
over even the raised ceiling: with zero action, episodes ended within 30 steps for 0/40 seeds
at s = 0.5, 1.0 and 1.2, 4/40 at 1.25 and 1.3, 17/40 at 1.5.

**Cache.** The scaled XML is written once per (robot, version, scale, stock-XML hash) into
``$SB3_GRCPO_CACHE`` or ``~/.cache/sb3_grcpo``: written to a temporary file in that folder and
moved into place with :func:`os.replace`, so processes building the same scale at once never
read a half-written file. Scale 1.0 uses the stock file itself unless it sets ``settotalmass``.
"""

from __future__ import annotations

import hashlib
import inspect
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.envs.mujoco import (
    ant_v4,
    ant_v5,
    half_cheetah_v4,
    half_cheetah_v5,
    hopper_v4,
    hopper_v5,
    walker2d_v4,
    walker2d_v5,
)
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils import EzPickle

from sb3_grcpo.envs.registration import (
    MAX_EPISODE_STEPS,
    ROBOTS,
    VARIANT_ENTRY_POINT,
    VARIANT_SCALES,
    VERSIONS,
    check_robot_version,
    env_id,
    variant_kwargs,
)
from sb3_grcpo.envs.tilt import TiltCost

#: Bodies whose contents are scaled (the hip of each leg).
HIP_BODIES: dict[str, tuple[str, ...]] = {
    "Ant": ("aux_1", "aux_2", "aux_3", "aux_4"),
    "HalfCheetah": ("bthigh", "fthigh"),
    "Hopper": ("thigh",),
    "Walker2d": ("thigh", "thigh_left"),
}
#: Stock XML file of each (robot, version), in Gymnasium's ``envs/mujoco/assets``.
STOCK_XML: dict[tuple[str, str], str] = {
    ("Ant", "v4"): "ant.xml",
    ("Ant", "v5"): "ant.xml",
    ("HalfCheetah", "v4"): "half_cheetah.xml",
    ("HalfCheetah", "v5"): "half_cheetah.xml",
    ("Hopper", "v4"): "hopper.xml",
    ("Hopper", "v5"): "hopper.xml",
    ("Walker2d", "v4"): "walker2d.xml",
    ("Walker2d", "v5"): "walker2d_v5.xml",
}
#: Height c of the standing body that is not leg, in ``z -> c + s (z - c)`` for healthy-z bounds.
UNSCALED_HEIGHT: dict[str, float] = {"Ant": 0.0, "Hopper": 0.30, "Walker2d": 0.30}
#: Leg scales accepted for each robot (inclusive).
LEG_SCALE_RANGE: dict[str, tuple[float, float]] = {
    "Ant": (0.5, 1.2),
    "HalfCheetah": (0.5, 1.5),
    "Hopper": (0.5, 1.5),
    "Walker2d": (0.5, 1.5),
}
#: MuJoCo's default geom density (kg/m^3), used where a model sets none.
MUJOCO_DEFAULT_DENSITY = 1000.0
#: Bump when the generated XML changes, so stale cache files are not reused.
_GENERATOR_REVISION = "2"
_CACHE_ENV_VAR = "SB3_GRCPO_CACHE"


def stock_xml_path(robot: str, version: str) -> Path:
    """Path of the stock Gymnasium XML of a robot.

    :param robot: one of :data:`ROBOTS`
    :param version: one of :data:`VERSIONS`
    :return: absolute path in Gymnasium's assets folder
    """
    check_robot_version(robot, version)
    return Path(inspect.getfile(MujocoEnv)).parent / "assets" / STOCK_XML[(robot, version)]


def check_leg_scale(leg_scale: float, robot: str) -> float:
    """Validate a leg scale for a robot; return it as a float.

    :param leg_scale: leg scale factor s
    :param robot: one of :data:`ROBOTS`
    :return: ``float(leg_scale)``
    """
    try:
        value = float(leg_scale)
    except (TypeError, ValueError):
        raise TypeError(f"leg_scale must be a number (e.g. 0.8), got {leg_scale!r}.") from None
    low, high = LEG_SCALE_RANGE[robot]
    if not (math.isfinite(value) and low <= value <= high):
        raise ValueError(
            f"leg_scale={leg_scale!r} is outside the range [{low}, {high}] where {robot} still stands "
            f"(see sb3_grcpo.envs.morphology); use a scale in it, e.g. {VARIANT_SCALES}."
        )
    return value


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split()]


def _format(values: list[float]) -> str:
    # repr round-trips a double exactly, so the compiled model holds exactly s * stock.
    return " ".join(repr(float(v)) for v in values)


def _scale_attribute(element: ET.Element, name: str, leg_scale: float) -> None:
    if name in element.attrib:
        element.set(name, _format([leg_scale * v for v in _floats(element.get(name, ""))]))


def scale_legs(root: ET.Element, hip_bodies: tuple[str, ...], leg_scale: float) -> None:
    """Scale everything inside each hip body by ``leg_scale``, in place.

    Child body, joint, site and camera ``pos``, geom ``fromto``, and for geoms placed by ``pos``
    the capsule/cylinder half-length ``size[1]``. The hip body's own ``pos``, radii, axes,
    orientations and joint ranges are kept.

    :param root: the ``<mujoco>`` element of a model
    :param hip_bodies: names of the hip bodies
    :param leg_scale: scale factor s
    """
    bodies = {body.get("name"): body for body in root.iter("body")}
    missing = [name for name in hip_bodies if name not in bodies]
    if missing:
        raise ValueError(f"Hip bodies {missing} not found in the model (bodies: {sorted(filter(None, bodies))}).")
    for name in hip_bodies:
        hip = bodies[name]
        for element in hip.iter():
            if element is hip:
                continue
            if element.tag == "geom":
                if "fromto" in element.attrib:
                    _scale_attribute(element, "fromto", leg_scale)
                    continue
                geom_type = element.get("type", "sphere")
                if geom_type not in ("capsule", "cylinder"):
                    raise ValueError(f"Cannot scale geom {element.get('name')!r} of type {geom_type!r} along a leg.")
                size = _floats(element.get("size", ""))
                size[1] *= leg_scale
                element.set("size", _format(size))
            if element.tag in ("body", "geom", "joint", "site", "camera"):
                _scale_attribute(element, "pos", leg_scale)


def sets_total_mass(root: ET.Element) -> bool:
    """Whether a model's compiler sets ``settotalmass`` (deprecated by MuJoCo).

    :param root: the ``<mujoco>`` element of a model
    :return: True when :func:`replace_settotalmass` changes it
    """
    compiler = root.find("compiler")
    return compiler is not None and "settotalmass" in compiler.attrib


def replace_settotalmass(root: ET.Element) -> None:
    """Replace the compiler's ``settotalmass`` by the default geom density that gives that total, in place.

    ``settotalmass`` (deprecated by MuJoCo) scales every body's mass and inertia by
    ``total / M``, with ``M`` the total mass from the geoms' densities. Every mass and inertia
    of a geom is its density times a volume integral, so the default density times ``total / M``
    gives the same model. Models without the attribute are left as they are.

    :param root: the ``<mujoco>`` element of a model whose masses all come from the default
        geom density (no ``mass``, ``density`` or ``<inertial>`` below ``<worldbody>``)
    """
    compiler = root.find("compiler")
    if compiler is None or not sets_total_mass(root):
        return
    worldbody = root.find("worldbody")
    explicit = [
        element.get("name") or element.tag
        for element in (worldbody.iter() if worldbody is not None else ())
        if element.tag == "inertial" or (element.tag == "geom" and ("mass" in element.attrib or "density" in element.attrib))
    ]
    if explicit or root.find("default/default") is not None:
        raise ValueError(
            f"Cannot replace settotalmass by one density: {explicit or 'nested default classes'} set their own mass; "
            "scale those masses explicitly."
        )
    total_mass = float(compiler.attrib.pop("settotalmass"))
    default = root.find("default")
    if default is None:
        default = ET.SubElement(root, "default")
    default_geom = default.find("geom")
    if default_geom is None:
        default_geom = ET.SubElement(default, "geom")
    density = float(default_geom.get("density", MUJOCO_DEFAULT_DENSITY))
    model_mass = mujoco.mj_getTotalmass(mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode")))
    default_geom.set("density", repr(density * total_mass / model_mass))


def lowest_point(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Lowest world z of any robot geom (not the world's) at the current kinematics.

    Exact for capsules and spheres, an oriented-bounding-box bound for other shapes.

    :param model: compiled model
    :param data: data after :func:`mujoco.mj_kinematics`
    :return: the lowest z
    """
    lowest = math.inf
    for geom in range(model.ngeom):
        if model.geom_bodyid[geom] == 0:
            continue
        center = data.geom_xpos[geom]
        rot = data.geom_xmat[geom].reshape(3, 3)
        size = model.geom_size[geom]
        geom_type = model.geom_type[geom]
        if geom_type == mujoco.mjtGeom.mjGEOM_SPHERE:
            z = center[2] - size[0]
        elif geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE:
            z = center[2] - abs(rot[2, 2]) * size[1] - size[0]
        else:
            aabb = model.geom_aabb[geom]  # local box: center (3), half sizes (3)
            z = center[2] + rot[2] @ aabb[:3] - np.abs(rot[2]) @ aabb[3:]
        lowest = min(lowest, float(z))
    return lowest


def _lowest_point_at_qpos0(root: ET.Element) -> float:
    model = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return lowest_point(model, data)


def lift_root(root: ET.Element, height: float) -> None:
    """Move the root body up by ``height``; a slide ``rootz`` joint with a ``ref`` follows.

    :param root: the ``<mujoco>`` element
    :param height: how far to lift (negative lowers)
    """
    worldbody = root.find("worldbody")
    robot_bodies = [] if worldbody is None else worldbody.findall("body")
    if len(robot_bodies) != 1:
        raise ValueError("Expected exactly one robot body under <worldbody>.")
    torso = robot_bodies[0]
    pos = _floats(torso.get("pos", "0 0 0"))
    pos[2] += height
    torso.set("pos", _format(pos))
    for joint in torso.findall("joint"):
        if joint.get("name") == "rootz" and "ref" in joint.attrib:
            joint.set("ref", repr(float(joint.get("ref", "0")) + height))
            joint_pos = _floats(joint.get("pos", "0 0 0"))
            if joint_pos[2] != 0.0:  # keep the slide's anchor on the floor, as the stock model has it
                joint_pos[2] -= height
                joint.set("pos", _format(joint_pos))


def scaled_xml(robot: str, version: str, leg_scale: float) -> str:
    """The XML text of a leg-scaled robot (legs scaled, ``settotalmass`` replaced, root lifted to the stock clearance).

    :param robot: one of :data:`ROBOTS`
    :param version: one of :data:`VERSIONS`
    :param leg_scale: scale factor s
    :return: the model as an XML string
    """
    stock_text = stock_xml_path(robot, version).read_text()
    stock, root = ET.fromstring(stock_text), ET.fromstring(stock_text)
    scale_legs(root, HIP_BODIES[robot], leg_scale)
    # the total mass is that of the scaled body; the stock one is compiled for its kinematics only
    replace_settotalmass(root)
    replace_settotalmass(stock)
    lift = _lowest_point_at_qpos0(stock) - _lowest_point_at_qpos0(root)
    if lift != 0.0:
        lift_root(root, lift)
    return ET.tostring(root, encoding="unicode")


def cache_dir() -> Path:
    """Folder of the generated XML files: ``$SB3_GRCPO_CACHE`` or ``~/.cache/sb3_grcpo``."""
    return Path(os.environ.get(_CACHE_ENV_VAR) or Path.home() / ".cache" / "sb3_grcpo")


def _scale_tag(leg_scale: float) -> str:
    return repr(float(leg_scale)).replace(".", "p").replace("-", "m")


def scaled_xml_path(robot: str, version: str, leg_scale: float) -> Path:
    """Path of the leg-scaled XML, generated on first use (the stock path for scale 1.0 without ``settotalmass``).

    The file name holds robot, version, scale and a hash of the stock XML and of this
    generator's revision. Written atomically (temporary file, then :func:`os.replace`).

    :param robot: one of :data:`ROBOTS`
    :param version: one of :data:`VERSIONS`
    :param leg_scale: scale factor s, in the robot's :data:`LEG_SCALE_RANGE`
    :return: absolute path of an XML file
    """
    check_robot_version(robot, version)
    leg_scale = check_leg_scale(leg_scale, robot)
    stock = stock_xml_path(robot, version)
    if leg_scale == 1.0 and not sets_total_mass(ET.parse(stock).getroot()):
        return stock
    digest = hashlib.sha256(stock.read_bytes() + _GENERATOR_REVISION.encode()).hexdigest()[:12]
    folder = cache_dir()
    path = folder / f"{robot.lower()}_{version}_leg{_scale_tag(leg_scale)}_{digest}.xml"
    if path.is_file():
        return path
    folder.mkdir(parents=True, exist_ok=True)
    text = scaled_xml(robot, version, leg_scale)
    fd, tmp_name = tempfile.mkstemp(dir=folder, prefix=path.stem + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as tmp_file:
            tmp_file.write(text)
        os.chmod(tmp_name, 0o644)  # mkstemp makes it private; the cache may be shared
        os.replace(tmp_name, path)
    except BaseException:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
        raise
    return path


def scaled_healthy_z_range(robot: str, healthy_z_range: tuple[float, float], leg_scale: float) -> tuple[float, float]:
    """Map torso-height bounds to the scaled body (module docstring).

    Hopper, Walker2d: both bounds ``z -> c + s (z - c)``. Ant: the floor is kept and the ceiling
    only raised, ``max(z, c + s (z - c))``, since its spawn height and torso are not scaled.
    ``inf`` stays ``inf``.

    :param robot: a robot of :data:`UNSCALED_HEIGHT`
    :param healthy_z_range: stock (min, max) torso height
    :param leg_scale: scale factor s
    :return: the scaled (min, max)
    """
    c = UNSCALED_HEIGHT[robot]
    low, high = (float(c + leg_scale * (z - c)) if math.isfinite(z) else float(z) for z in healthy_z_range)
    if robot == "Ant":
        low, high = float(healthy_z_range[0]), max(float(healthy_z_range[1]), high)
    return low, high


class MorphologyEnvMixin:
    """Builds the parent Gymnasium MuJoCo env on the leg-scaled XML.

    :param leg_scale: scale factor s of every leg segment below the hip (m in the paper)
    :param kwargs: the parent env's kwargs; ``healthy_z_range`` defaults to the stock bounds
        mapped to the scaled body (module docstring); ``xml_file`` is not accepted
    """

    robot: ClassVar[str]
    version: ClassVar[str]

    def __init__(self, leg_scale: float = 1.0, **kwargs: Any) -> None:
        if "xml_file" in kwargs:
            raise ValueError(
                "xml_file is generated from the stock model and leg_scale; to run another model use Gymnasium's "
                f"{self.robot}-{self.version} with xml_file directly."
            )
        self.leg_scale = check_leg_scale(leg_scale, self.robot)
        self.morphology_xml = str(scaled_xml_path(self.robot, self.version, self.leg_scale))
        parameters = inspect.signature(super().__init__).parameters
        if "healthy_z_range" in parameters and "healthy_z_range" not in kwargs and self.robot in UNSCALED_HEIGHT:
            stock_range = parameters["healthy_z_range"].default
            kwargs["healthy_z_range"] = scaled_healthy_z_range(self.robot, stock_range, self.leg_scale)
        super().__init__(**kwargs)  # type: ignore[call-arg]
        # The parent recorded its own positional args; record ours so pickling rebuilds this class.
        EzPickle.__init__(self, leg_scale=self.leg_scale, **kwargs)  # type: ignore[arg-type]

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        self.fullpath = self.morphology_xml
        return super()._initialize_simulation()  # type: ignore[misc]


class AntMorphologyEnvV4(MorphologyEnvMixin, ant_v4.AntEnv):
    """Ant-v4 with scaled legs."""

    robot, version = "Ant", "v4"


class AntMorphologyEnvV5(MorphologyEnvMixin, ant_v5.AntEnv):
    """Ant-v5 with scaled legs."""

    robot, version = "Ant", "v5"


class HalfCheetahMorphologyEnvV4(MorphologyEnvMixin, half_cheetah_v4.HalfCheetahEnv):
    """HalfCheetah-v4 with scaled legs."""

    robot, version = "HalfCheetah", "v4"


class HalfCheetahMorphologyEnvV5(MorphologyEnvMixin, half_cheetah_v5.HalfCheetahEnv):
    """HalfCheetah-v5 with scaled legs."""

    robot, version = "HalfCheetah", "v5"


class HopperMorphologyEnvV4(MorphologyEnvMixin, hopper_v4.HopperEnv):
    """Hopper-v4 with scaled legs."""

    robot, version = "Hopper", "v4"


class HopperMorphologyEnvV5(MorphologyEnvMixin, hopper_v5.HopperEnv):
    """Hopper-v5 with scaled legs."""

    robot, version = "Hopper", "v5"


class Walker2dMorphologyEnvV4(MorphologyEnvMixin, walker2d_v4.Walker2dEnv):
    """Walker2d-v4 with scaled legs."""

    robot, version = "Walker2d", "v4"


class Walker2dMorphologyEnvV5(MorphologyEnvMixin, walker2d_v5.Walker2dEnv):
    """Walker2d-v5 with scaled legs."""

    robot, version = "Walker2d", "v5"


MORPHOLOGY_ENV_CLASSES: dict[tuple[str, str], type[MorphologyEnvMixin]] = {
    (cls.robot, cls.version): cls
    for cls in (
        AntMorphologyEnvV4,
        AntMorphologyEnvV5,
        HalfCheetahMorphologyEnvV4,
        HalfCheetahMorphologyEnvV5,
        HopperMorphologyEnvV4,
        HopperMorphologyEnvV5,
        Walker2dMorphologyEnvV4,
        Walker2dMorphologyEnvV5,
    )
}


def make_variant_env(
    robot: str, leg_scale: float, version: str = "v4", cos_min: float | None = None, **env_kwargs: Any
) -> TiltCost:
    """Entry point of the registered ids: the leg-scaled env wrapped in :class:`TiltCost`.

    ``gym.make`` adds the env checker, order enforcing and the ``TimeLimit`` around it.

    :param robot: one of :data:`ROBOTS`
    :param leg_scale: scale factor s, in the robot's :data:`LEG_SCALE_RANGE`
    :param version: one of :data:`VERSIONS`
    :param cos_min: tilt threshold of the cost (None: the robot's default, see :class:`TiltCost`)
    :param env_kwargs: kwargs of the Gymnasium MuJoCo env
    :return: the wrapped env
    """
    check_robot_version(robot, version)
    env = MORPHOLOGY_ENV_CLASSES[(robot, version)](leg_scale=leg_scale, **env_kwargs)
    return TiltCost(env, cos_min=cos_min)  # type: ignore[arg-type]


def make_morphology_env(robot: str, leg_scale: float, version: str = "v4", **env_kwargs: Any) -> gym.Env:
    """Build a robot with any leg scale, as ``gym.make`` builds the registered ids.

    ``make_morphology_env("Hopper", 0.8)`` is equivalent to ``gym.make("HopperShortLeg-v4")``:
    TimeLimit of 1000 steps, :class:`TiltCost`, Hopper's ``healthy_angle_range=(-1, 1)``.

    :param robot: one of :data:`ROBOTS`
    :param leg_scale: scale factor s of the legs, in :data:`LEG_SCALE_RANGE`
    :param version: one of :data:`VERSIONS`
    :param env_kwargs: override the defaults: env kwargs (``healthy_z_range``, ``render_mode``, ...),
        ``cos_min`` (TiltCost threshold), and ``gym.make``'s ``max_episode_steps`` / ``disable_env_checker``
    :return: the env
    """
    check_robot_version(robot, version)
    leg_scale = check_leg_scale(leg_scale, robot)
    variant = next((name for name, scale in VARIANT_SCALES.items() if scale == leg_scale), None)
    spec = EnvSpec(
        id=env_id(robot, variant, version) if variant else f"{robot}Morphology-{version}",
        entry_point=VARIANT_ENTRY_POINT,
        max_episode_steps=MAX_EPISODE_STEPS,
        kwargs=variant_kwargs(robot, leg_scale, version),
    )
    return gym.make(spec, **env_kwargs)


__all__ = [
    "HIP_BODIES",
    "LEG_SCALE_RANGE",
    "MORPHOLOGY_ENV_CLASSES",
    "ROBOTS",
    "VERSIONS",
    "make_morphology_env",
    "make_variant_env",
    "scaled_xml",
    "scaled_xml_path",
]
