"""Rigid skeleton in MuJoCo: body specs from the builder → MJCF text → MjModel/MjData.

The MJCF is generated here from the anatomy and never edited by hand. Every body's frame is
world-aligned at rest with its origin at its joint (spine: its centre of mass; sternum: its centre),
so an anchor's local coordinates are its rest position minus the body origin. Contacts are disabled:
bones touch only through joints, cartilage springs and muscle elements (Sec. 5).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Mapping
from xml.sax.saxutils import quoteattr

import numpy as np

ROD_RADIUS = 0.008  #: m, cross-section radius used for rib/sternum inertia and capsules


@dataclass(frozen=True)
class RigidBodySpec:
    """One rigid body, in world coordinates at rest.

    Attributes
    ----------
    name : str
    parent : int
        0 for a body on the world (spine, sternum), 1 for a body on the spine (a rib).
    origin : (3,) float64 [m]
        The body frame's origin (its joint).
    mass : float [kg]
    com : (3,) float64 [m] or None
        Centre of mass; None to derive it (with ``inertia``) from the polyline.
    inertia : (3, 3) float64 [kg m^2] or None
        About the com.
    joint : str
        "ground" (spine: springs to ground), "ball" (rib on the spine), "free" (sternum).
    polyline : (P, 3) float64 [m]
        Centre line used for capsules and, when com is None, the inertia.
    radius : float [m]
        Cross-section radius for the inertia's thickness term.
    rib_number : int
        Anatomical number 1..10 of a rib, 0 for other bodies.
    """

    name: str
    parent: int
    origin: np.ndarray
    mass: float
    com: np.ndarray | None
    inertia: np.ndarray | None
    joint: str
    polyline: np.ndarray
    radius: float = ROD_RADIUS  #: m, cross-section radius for the inertia's thickness term
    rib_number: int = 0         #: anatomical number 1..10 of a rib, 0 for other bodies

    def with_rod_inertia(self) -> "RigidBodySpec":
        """Fill com/inertia from the polyline as a thin uniform rod of the body's mass.

        Returns
        -------
        RigidBodySpec
            ``self`` when com and inertia are both given, else a copy with them filled in.
        """
        if self.com is not None and self.inertia is not None:
            return self
        pts = np.asarray(self.polyline, dtype=np.float64)
        mid = 0.5 * (pts[1:] + pts[:-1])
        seg = np.linalg.norm(pts[1:] - pts[:-1], axis=1)
        w = self.mass * seg / seg.sum()
        com = (w[:, None] * mid).sum(axis=0) / self.mass
        r = mid - com
        inertia = np.zeros((3, 3))
        for wi, ri in zip(w, r):
            inertia += wi * (np.dot(ri, ri) * np.eye(3) - np.outer(ri, ri))
        inertia += np.eye(3) * 0.5 * self.mass * self.radius ** 2  # thickness: keeps the tensor well conditioned
        return replace(self, com=com, inertia=inertia)


def _vec(x: np.ndarray) -> str:
    return " ".join(f"{float(c):.9g}" for c in np.ravel(x))


def build_mjcf(bodies: list[RigidBodySpec], cfg: Mapping, *, timestep: float, gravity: float,
               visual_geoms: bool = False) -> str:
    """MJCF text for the torso skeleton. Body ids follow list order (spine = 1).

    Bodies carry explicit inertia; capsule geoms along each body's centre line are added only with
    ``visual_geoms`` (for viewing the MJCF), since MuJoCo spends a third of a step placing them.

    Parameters
    ----------
    bodies : list of RigidBodySpec
        The spine first, with com and inertia filled in.
    cfg : mapping
        The anatomy config; its ``spine`` (ground springs) and ``ribs`` (joint friction and stiffness)
        tables are read.
    timestep : float [s]
    gravity : float [m/s^2]
        Along -Y.
    visual_geoms : bool
        Add the capsules.

    Returns
    -------
    str
    """
    spine_cfg, rib_cfg = cfg["spine"], cfg["ribs"]
    total_mass = sum(b.mass for b in bodies)
    # The chair and pelvis carry the skeleton's weight: preload the vertical ground spring so the rest
    # pose is its equilibrium instead of sagging by m g / k.
    preload = total_mass * gravity / spine_cfg["ground_stiffness"] if spine_cfg["ground_stiffness"] > 0 else 0.0
    lines = [
        '<mujoco model="tidal_torso">',
        '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
        # 17 digits: MuJoCo and the gut step by the very same dt
        f'  <option timestep="{timestep:.17g}" gravity="0 {-gravity:.9g} 0" integrator="Euler">',
        '    <flag contact="disable" constraint="disable"/>',
        '  </option>',
        '  <default><geom contype="0" conaffinity="0" group="1" rgba="0.9 0.85 0.75 1"/></default>',
        '  <worldbody>',
    ]

    def inertial(b: RigidBodySpec) -> str:
        c = b.com - b.origin
        I = b.inertia
        full = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
        return f'<inertial pos="{_vec(c)}" mass="{b.mass:.9g}" fullinertia="{_vec(full)}"/>'

    def capsules(b: RigidBodySpec, indent: str) -> list[str]:
        if not visual_geoms:
            return []
        pts = np.asarray(b.polyline) - b.origin
        step = max(1, len(pts) // 8)
        keep = pts[::step]
        if not np.allclose(keep[-1], pts[-1]):
            keep = np.vstack([keep, pts[-1]])
        return [f'{indent}<geom type="capsule" size="{ROD_RADIUS:.9g}" fromto="{_vec(p)} {_vec(q)}"/>'
                for p, q in zip(keep[:-1], keep[1:]) if np.linalg.norm(q - p) > 1e-6]

    spine = bodies[0]
    lines.append(f'    <body name={quoteattr(spine.name)} pos="{_vec(spine.origin)}">')
    for axis, ref in (("1 0 0", 0.0), ("0 1 0", preload), ("0 0 1", 0.0)):
        lines.append(f'      <joint name="spine_slide_{axis.replace(" ", "")}" type="slide" axis="{axis}" '
                     f'stiffness="{spine_cfg["ground_stiffness"]:.9g}" damping="{spine_cfg["ground_damping"]:.9g}" '
                     f'springref="{ref:.9g}"/>')
    lines.append(f'      <joint name="spine_ball" type="ball" stiffness="{spine_cfg["ground_rot_stiffness"]:.9g}" '
                 f'damping="{spine_cfg["ground_rot_damping"]:.9g}"/>')
    lines.append('      ' + inertial(spine))
    lines += capsules(spine, '      ')
    for b in bodies[1:]:
        if b.parent != 1:
            continue
        stiffness = rib_cfg["joint_stiffness"][b.rib_number - 1]
        lines.append(f'      <body name={quoteattr(b.name)} pos="{_vec(b.origin - spine.origin)}">')
        lines.append(f'        <joint name="{b.name}_joint" type="ball" damping="{rib_cfg["joint_friction"]:.9g}" '
                     f'stiffness="{stiffness:.9g}"/>')
        lines.append('        ' + inertial(b))
        lines += capsules(b, '        ')
        lines.append('      </body>')
    lines.append('    </body>')
    for b in bodies[1:]:
        if b.parent != 0:
            continue
        lines.append(f'    <body name={quoteattr(b.name)} pos="{_vec(b.origin)}">')
        lines.append(f'      <freejoint name="{b.name}_free"/>')
        lines.append('      ' + inertial(b))
        lines += capsules(b, '      ')
        lines.append('    </body>')
    lines += ['  </worldbody>', '</mujoco>', '']
    return "\n".join(lines)
