"""One blueprint per object class: random proportions drawn from a seed, parts as SDFs.

Frames before centring (the generator re-centres at the bounding-box centre afterwards):

* elongated tools (hammer, knife, screwdriver, scissors, spoon, flashlight, spatula, wrench, fork,
  ladle, toothbrush, pan): the long axis is +x, the grip end toward -x and the working end
  (head, blade, shaft, bowl, tines, dish) toward +x; the tool lies flat with +z up, its flat
  side (blade plane, scissors plane) in the xy plane;
* upright objects (mug, bottle): the body axis is +z, standing on z = 0; the mug handle is at +x.

Sizes are metres. Each builder takes a ``numpy.random.Generator`` and returns a :class:`Blueprint`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from database.shapes import sdf as S

_X_TO_MINUS_X = np.diag([-1.0, -1.0, 1.0])  # local x along world -x (rotation about z by pi)
_X_TO_Y = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # columns: local axes


@dataclass
class Blueprint:
    """What the mesher needs: the solid, one SDF per part (for labels), a sampling box and step."""

    part_names: tuple[str, ...]
    parts: list[S.SDF]
    lo_m: tuple[float, float, float]
    hi_m: tuple[float, float, float]
    voxel_m: float
    solid: S.SDF | None = None  # default: smooth union of the parts with ``fillet_m``
    fillet_m: float = 0.002
    params: dict[str, float] = field(default_factory=dict)

    def whole(self) -> S.SDF:
        return self.solid if self.solid is not None else S.smooth_union(self.parts, self.fillet_m)


Builder = Callable[[np.random.Generator], Blueprint]


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _split_x(solid: S.SDF, x_cut_m: float) -> list[S.SDF]:
    """The parts of ``solid`` below and above the plane x = x_cut."""
    return [S.intersect(solid, S.half_space((1, 0, 0), x_cut_m)),
            S.intersect(solid, S.half_space((-1, 0, 0), -x_cut_m))]


def _cup(r_bottom_m: float, r_top_m: float, height_m: float, wall_m: float, floor_m: float
         ) -> tuple[S.SDF, S.SDF]:
    """An open cup standing on z = 0 (tapered wall): returns (cup solid, cavity)."""
    outer = S.revolve([0.0, height_m], [r_bottom_m, r_top_m])
    slope = (r_top_m - r_bottom_m) / height_m
    top = height_m + 0.02
    cavity = S.revolve([floor_m, top], [r_bottom_m + slope * floor_m - wall_m, r_bottom_m + slope * top - wall_m])
    return S.subtract(outer, cavity), cavity


def mug(rng: np.random.Generator) -> Blueprint:
    r = _u(rng, 0.034, 0.045)
    h = _u(rng, 0.08, 0.11)
    r_top = r * _u(rng, 1.0, 1.12)
    wall = _u(rng, 0.0035, 0.005)
    body, cavity = _cup(r, r_top, h, wall, _u(rng, 0.006, 0.009))
    z_top, z_bot = _u(rng, 0.72, 0.86) * h, _u(rng, 0.16, 0.35) * h
    reach = _u(rng, 0.022, 0.035)
    squareness = _u(rng, 0.45, 1.0)  # 1 = round C handle, lower = squarer D handle
    r_handle = _u(rng, 0.0045, 0.007)
    theta = np.linspace(-np.pi / 2, np.pi / 2, 17)
    c, s = np.cos(theta), np.sin(theta)
    z = (z_top + z_bot) / 2 + (z_top - z_bot) / 2 * np.sign(s) * np.abs(s) ** squareness
    x = r + (r_top - r) * z / h - wall / 2 + reach * np.abs(c) ** squareness
    handle = S.subtract(S.tube(np.stack([x, 0 * x, z], 1), r_handle), cavity)
    ext = r_top + 0.005
    return Blueprint(("body", "handle"), [body, handle], (-ext, -ext, -0.004),
                     (r_top + reach + r_handle + 0.005, ext, h + 0.004), voxel_m=wall / 2.4,
                     params=dict(radius_m=r, height_m=h, top_radius_m=r_top, wall_m=wall, reach_m=reach))


def hammer(rng: np.random.Generator) -> Blueprint:
    length = _u(rng, 0.25, 0.33)
    hw, ht = _u(rng, 0.013, 0.018), _u(rng, 0.009, 0.012)
    handle = S.plate([0.0, 0.1 * length, 0.7 * length, length],
                     [hw * 1.15, hw, hw * 0.8, hw * 0.85], [ht * 1.1, ht, ht * 0.85, ht * 0.9],
                     rounding_m=ht * 0.85)
    hx = _u(rng, 0.011, 0.015)
    r_face = max(_u(rng, 0.012, 0.016), ht * 1.15)
    y_face = _u(rng, 0.045, 0.065)
    xh = length - 0.6 * hx
    block = S.placed(S.box((hx, 0.02, r_face * 0.95), rounding_m=0.003), (xh, 0, 0))
    face = S.placed(S.revolve([-y_face, -y_face + 0.004, 0.0], [r_face * 0.9, r_face, r_face * 0.95], axis=1),
                    (xh, 0, 0))
    claw = rng.random() < 0.6
    if claw:
        y_claw = _u(rng, 0.045, 0.07)
        curl = _u(rng, 0.008, 0.025)
        back = S.plate([0.0, 0.5 * y_claw, y_claw], [hx, hx * 0.7, 0.004], [r_face * 0.9, r_face * 0.6, 0.004],
                       width_offset_m=[0.0, -0.3 * curl, -curl], rounding_m=0.0015)
        y_back = y_claw
    else:
        y_back = _u(rng, 0.03, 0.045)
        back = S.revolve([0.0, 0.6 * y_back, y_back - 0.004, y_back],
                         [r_face * 0.9, r_face * 0.7, r_face * 0.5, r_face * 0.3], axis=1)
    back = S.placed(back, (xh, 0, 0), _X_TO_Y if claw else None)
    head = S.union(block, face, back)
    zmax = r_face + 0.004
    return Blueprint(("handle", "head"), [handle, head], (-0.004, -y_face - 0.004, -zmax),
                     (length + 0.01, y_back + 0.006, zmax), voxel_m=0.0016,
                     params=dict(length_m=length, handle_half_width_m=hw, face_length_m=y_face,
                                 back_length_m=y_back, claw=float(claw)))


def pan(rng: np.random.Generator) -> Blueprint:
    r_b = _u(rng, 0.075, 0.115)
    r_t = r_b + _u(rng, 0.012, 0.03)
    h = _u(rng, 0.035, 0.055)
    wall = _u(rng, 0.0045, 0.0055)
    dish, cavity = _cup(r_b, r_t, h, wall, wall * 1.2)
    length = _u(rng, 0.15, 0.22)
    hw, ht = _u(rng, 0.011, 0.016), _u(rng, 0.005, 0.0075)
    rise = np.tan(np.radians(_u(rng, 4.0, 15.0)))
    z0 = h - _u(rng, 0.008, 0.014)
    x0 = r_b + (r_t - r_b) * z0 / h - wall / 2
    knots = [0.0, 0.3 * length, length]
    bar = S.plate(knots, [hw * 0.8, hw * 0.9, hw * 1.15], [ht, ht, ht * 0.9],
                  thickness_offset_m=[rise * k for k in knots], rounding_m=ht * 0.8)
    hole = rng.random() < 0.5
    if hole:
        u_hole = length - 0.022
        bar = S.subtract(bar, S.placed(S.revolve([-0.05, 0.05], [0.005, 0.005]), (u_hole, 0, 0)))
    handle = S.subtract(S.placed(bar, (-x0, 0, z0), _X_TO_MINUS_X), cavity)
    ext = r_t + 0.004
    return Blueprint(("pan", "handle"), [dish, handle], (-(x0 + length + 0.006), -ext, -0.004),
                     (ext, ext, max(h, z0 + rise * length + ht) + 0.006), voxel_m=0.0024,
                     params=dict(bottom_radius_m=r_b, top_radius_m=r_t, height_m=h,
                                 handle_length_m=length, hanging_hole=float(hole)))


def knife(rng: np.random.Generator) -> Blueprint:
    lh = _u(rng, 0.09, 0.13)
    hw, ht = _u(rng, 0.008, 0.012), _u(rng, 0.006, 0.009)
    handle = S.plate([0.0, 0.15 * lh, 0.85 * lh, lh], [hw * 0.9, hw, hw, hw * 0.95],
                     [ht * 0.9, ht, ht, ht * 0.9], rounding_m=ht * 0.7)
    lb = _u(rng, 0.10, 0.20)
    wb = _u(rng, 0.018, 0.036)
    tb = _u(rng, 0.0014, 0.0018)
    tip = _u(rng, 0.0, 0.45) * wb / 2  # tip height: 0 = centred point, higher = slicer/chef profile
    k = [lh - 0.008, lh + 0.05 * lb, lh + 0.6 * lb, lh + 0.9 * lb, lh + lb]
    top = np.array([0.45 * wb, 0.5 * wb, 0.5 * wb, 0.42 * wb, tip])
    bot = np.array([-0.25 * wb, -0.5 * wb, -0.46 * wb, -0.25 * wb, tip])
    shift = -0.5 * wb + min(hw, 0.4 * wb)  # spine roughly in line with the top of the grip
    blade = S.plate(k, (top - bot) / 2, [tb, tb, tb, tb * 0.9, tb * 0.7],
                    width_offset_m=(top + bot) / 2 + shift, rounding_m=tb * 0.6)
    ymax = max(hw, 0.5 * wb + shift) + 0.004
    return Blueprint(("handle", "blade"), [handle, blade], (-0.004, min(-hw, -0.5 * wb + shift) - 0.004,
                     -ht - 0.004), (lh + lb + 0.004, ymax, ht + 0.004), voxel_m=0.00095, fillet_m=0.0015,
                     params=dict(handle_length_m=lh, blade_length_m=lb, blade_width_m=wb))


def screwdriver(rng: np.random.Generator) -> Blueprint:
    lh = _u(rng, 0.08, 0.12)
    rh = _u(rng, 0.012, 0.019)
    flutes = int(rng.choice([0, 5, 6]))
    handle = S.revolve([0.0, 0.08 * lh, 0.5 * lh, 0.9 * lh, lh],
                       [0.75 * rh, rh, rh * _u(rng, 0.9, 1.05), 0.75 * rh, 0.45 * rh], axis=0,
                       ripple=(flutes, _u(rng, 0.0006, 0.0012)))
    ls = _u(rng, 0.06, 0.15)
    rs = _u(rng, 0.0028, 0.0042)
    tip_len = _u(rng, 0.008, 0.014)
    end = lh + ls
    rod = S.revolve([lh - 0.01, end - tip_len], [rs, rs], axis=0)
    flat = rng.random() < 0.5
    if flat:
        tip = S.plate([end - tip_len - 0.001, end], [rs, rs * 1.2], [rs, rs * 0.45])
    else:
        tip = S.revolve([end - tip_len - 0.001, end - 0.001, end], [rs, rs * 0.35, rs * 0.2], axis=0)
    e = rh * 1.1 + 0.004
    return Blueprint(("handle", "shaft"), [handle, S.union(rod, tip)], (-0.004, -e, -e), (end + 0.004, e, e),
                     voxel_m=0.00095, fillet_m=0.0015,
                     params=dict(handle_length_m=lh, handle_radius_m=rh, shaft_length_m=ls,
                                 shaft_radius_m=rs, flat_tip=float(flat), flutes=float(flutes)))


def scissors(rng: np.random.Generator) -> Blueprint:
    lb = _u(rng, 0.07, 0.11)
    wb = _u(rng, 0.007, 0.011)
    tb = _u(rng, 0.0013, 0.0017)
    half_open = np.radians(_u(rng, 0.0, 6.0))
    rt = _u(rng, 0.0035, 0.005)
    reach = _u(rng, 0.045, 0.06)
    blades, handles = [], []
    for side, loop in ((1.0, (_u(rng, 0.011, 0.014), _u(rng, 0.008, 0.010))),
                       (-1.0, (_u(rng, 0.016, 0.023), _u(rng, 0.009, 0.012)))):
        rot = S.rotation("z", side * half_open)
        blade = S.plate([-0.015, 0.0, 0.6 * lb, lb], [0.6 * wb, wb, 0.6 * wb, 0.0015], [tb] * 4,
                        width_offset_m=[-side * 0.2 * wb, side * 0.2 * wb, side * 0.4 * wb, side * 0.5 * wb],
                        thickness_offset_m=[side * tb] * 4, rounding_m=tb * 0.8)
        blades.append(S.placed(blade, rot=rot))
        centre = np.array([-reach - loop[0], side * (loop[1] + rt + 0.002), 0.0])
        arm = np.array([[-0.012, side * 0.002, 0.0], [centre[0] + loop[0] * 0.7, centre[1] * 0.7, 0.0]])
        handles.append(S.placed(S.union(S.placed(S.ring(loop, rt), centre), S.tube(arm, rt)), rot=rot))
    pivot = S.revolve([-2 * tb - 0.0008, 2 * tb + 0.0008], [0.004, 0.004])
    ext_x = reach + 2 * 0.023 + rt + 0.006
    ext_y = 2 * 0.012 + 2 * rt + 0.008 + ext_x * np.sin(half_open)
    return Blueprint(("handles", "blades"), [S.union(*handles), S.union(pivot, *blades)],
                     (-ext_x, -ext_y, -rt - 0.004), (lb + 0.004, ext_y, rt + 0.004), voxel_m=0.00095,
                     fillet_m=0.0012, params=dict(blade_length_m=lb, half_open_rad=half_open))


def spoon(rng: np.random.Generator) -> Blueprint:
    lh = _u(rng, 0.09, 0.13)
    tb = _u(rng, 0.0014, 0.0018)
    a, b, c = _u(rng, 0.022, 0.035), _u(rng, 0.015, 0.022), _u(rng, 0.007, 0.013)
    w_end = _u(rng, 0.006, 0.009)
    lift = _u(rng, 0.004, 0.018)
    k = [0.0, 0.25 * lh, 0.85 * lh, lh + 0.004]
    handle = S.plate(k, [w_end, w_end * 1.05, 0.0035, 0.0045], [tb] * 4,
                     thickness_offset_m=[c + lift, c + 0.7 * lift, c - tb, c - tb], rounding_m=tb * 0.6)
    cup = S.placed(S.ellipsoid((a, b, c)), (lh + a, 0, c))
    bowl = S.intersect(S.shell(cup, tb), S.half_space((0, 0, 1), c))
    return Blueprint(("handle", "bowl"), [handle, bowl], (-0.004, -max(b, w_end) - 0.005, -tb - 0.004),
                     (lh + 2 * a + tb + 0.004, max(b, w_end) + 0.005, c + lift + tb + 0.004),
                     voxel_m=0.00095, fillet_m=0.0015,
                     params=dict(handle_length_m=lh, bowl_length_m=2 * a, bowl_width_m=2 * b, depth_m=c))


def flashlight(rng: np.random.Generator) -> Blueprint:
    rb = _u(rng, 0.011, 0.018)
    lb = _u(rng, 0.08, 0.17)
    rh = rb * _u(rng, 1.2, 1.7)
    lh = _u(rng, 0.025, 0.05)
    knurl = int(rng.choice([0, 10]))
    tube = S.revolve([0.0, 0.004, lb, lb + 0.6 * lh, lb + lh], [rb * 0.92, rb, rb, rh, rh], axis=0,
                     ripple=(knurl, 0.0004))
    lens = S.revolve([lb + lh - 0.003, lb + lh + 0.01], [rh - 0.002, rh - 0.002], axis=0)
    solid = S.subtract(tube, lens)
    parts = _split_x(solid, lb)
    if rng.random() < 0.7:
        button = S.placed(S.box((0.006, 0.004, 0.003), rounding_m=0.0015), (_u(rng, 0.5, 0.85) * lb, 0, rb))
        solid = S.smooth_union([solid, button], 0.001)
        parts[0] = S.union(parts[0], button)
    e = rh + 0.005
    return Blueprint(("body", "head"), parts, (-0.004, -e, -e), (lb + lh + 0.004, e, e), voxel_m=0.0015,
                     solid=solid, params=dict(body_length_m=lb, body_radius_m=rb, head_radius_m=rh))


def bottle(rng: np.random.Generator) -> Blueprint:
    rb = _u(rng, 0.028, 0.045)
    h = _u(rng, 0.18, 0.28)
    rn = _u(rng, 0.011, 0.016)
    rc = rn + _u(rng, 0.001, 0.003)
    hc = _u(rng, 0.015, 0.025)
    zs = _u(rng, 0.55, 0.75) * h
    zn = h - hc - _u(rng, 0.015, 0.035)
    knots = [0.0, 0.004, zs, zs + 0.6 * (zn - zs), zn, h - hc, h - hc + 0.0008, h - 0.002, h]
    radii = [rb * 0.94, rb, rb, 0.5 * (rb + rn) + 0.15 * (rb - rn), rn, rn, rc, rc, rc * 0.9]
    if rng.random() < 0.4:  # a waist
        knots.insert(2, _u(rng, 0.3, 0.45) * h)
        radii.insert(2, rb * _u(rng, 0.85, 0.95))
    oval = _u(rng, 0.6, 1.0) if rng.random() < 0.4 else 1.0
    solid = S.revolve(knots, radii, ellipticity=oval)
    z_cut = zn - _u(rng, 0.0, 0.008)
    parts = [S.intersect(solid, S.half_space((0, 0, 1), z_cut)), S.intersect(solid, S.half_space((0, 0, -1), -z_cut))]
    e = rb + 0.004
    return Blueprint(("body", "neck_cap"), parts, (-e, -e * oval, -0.004), (e, e * oval, h + 0.004),
                     voxel_m=0.002, solid=solid, params=dict(radius_m=rb, height_m=h, neck_radius_m=rn,
                                                              ellipticity=oval))


def spatula(rng: np.random.Generator) -> Blueprint:
    lh = _u(rng, 0.14, 0.2)
    hw, ht = _u(rng, 0.009, 0.013), _u(rng, 0.006, 0.009)
    handle = S.plate([0.0, 0.1 * lh, lh], [hw, hw, hw * 0.7], [ht, ht, ht * 0.7], rounding_m=ht * 0.7)
    lbl = _u(rng, 0.08, 0.12)
    wb = _u(rng, 0.028, 0.048)
    tb = 0.0018
    drop = np.tan(np.radians(_u(rng, 5.0, 20.0)))
    k = np.array([lh - 0.01, lh + 0.15 * lbl, lh + 0.4 * lbl, lh + lbl - 0.003, lh + lbl])
    blade = S.plate(k, [0.006, 0.5 * wb, wb, wb, wb - 0.003], [tb] * 5,
                    thickness_offset_m=-drop * np.maximum(k - lh, 0), rounding_m=tb * 0.8)
    slots = rng.random() < 0.5
    if slots:
        cutters = [S.placed(S.box((0.3 * lbl, 0.002, 0.02)), (lh + 0.62 * lbl, y, -drop * 0.62 * lbl))
                   for y in np.linspace(-0.5 * wb, 0.5 * wb, 3)]
        blade = S.subtract(blade, *cutters)
    e = wb + 0.005
    return Blueprint(("handle", "blade"), [handle, blade], (-0.004, -e, -drop * lbl - tb - 0.005),
                     (lh + lbl + 0.004, e, ht + 0.004), voxel_m=0.0011, fillet_m=0.0015,
                     params=dict(handle_length_m=lh, blade_length_m=lbl, blade_width_m=2 * wb, slots=float(slots)))


def wrench(rng: np.random.Generator) -> Blueprint:
    lh = _u(rng, 0.10, 0.22)
    hw = _u(rng, 0.007, 0.011)
    th = _u(rng, 0.0025, 0.0035)
    handle = S.plate([0.0, 0.05 * lh, lh], [hw * 0.9, hw, hw * 1.2], [th] * 3, rounding_m=th * 0.7)
    rh = _u(rng, 0.016, 0.026)
    t_head = th * _u(rng, 1.2, 1.5)
    centre = (lh + 0.7 * rh, 0.0, 0.0)
    disc = S.placed(S.revolve([-t_head, t_head], [rh, rh]), centre)
    jaw = _u(rng, 0.4, 0.6) * rh
    angle = np.radians(_u(rng, 10.0, 20.0))
    slot = S.placed(S.box((rh, jaw, 0.02)), (centre[0] + 0.8 * rh * np.cos(angle), 0.8 * rh * np.sin(angle), 0),
                    S.rotation("z", angle))
    head = S.subtract(disc, slot)
    e = rh + 0.005
    return Blueprint(("handle", "head"), [handle, head], (-0.004, -e, -t_head - 0.004),
                     (lh + 1.7 * rh + 0.004, e, t_head + 0.004), voxel_m=0.0011, fillet_m=0.003,
                     params=dict(handle_length_m=lh, head_radius_m=rh, jaw_m=2 * jaw))


def fork(rng: np.random.Generator) -> Blueprint:
    lh = _u(rng, 0.10, 0.13)
    tb = _u(rng, 0.0013, 0.0016)
    w_end = _u(rng, 0.006, 0.009)
    lift = _u(rng, 0.004, 0.014)
    handle = S.plate([0.0, 0.25 * lh, 0.9 * lh, lh + 0.003], [w_end, w_end * 1.05, 0.0035, 0.004], [tb] * 4,
                     thickness_offset_m=[lift, 0.7 * lift, 0.0, 0.0], rounding_m=tb * 0.6)
    lbase = _u(rng, 0.018, 0.026)
    wf = _u(rng, 0.011, 0.014)
    n = int(rng.choice([3, 4]))
    tw = _u(rng, 0.0013, 0.0017)
    lt = _u(rng, 0.03, 0.045)
    bend = _u(rng, 0.0, 0.006)
    base = S.plate([lh, lh + lbase], [0.004, wf], [tb, tb], thickness_offset_m=[0.0, bend * 0.3],
                   rounding_m=tb * 0.8)
    tines = [S.plate([lh + lbase - 0.002, lh + lbase + lt - 0.002, lh + lbase + lt], [tw, tw * 0.8, tw * 0.4],
                     [tb, tb, tb * 0.8], width_offset_m=[y] * 3, thickness_offset_m=[bend * 0.3, bend, bend],
                     rounding_m=tb * 0.7)
             for y in np.linspace(-(wf - tw), wf - tw, n)]
    e = max(wf, w_end) + 0.004
    return Blueprint(("handle", "tines"), [handle, S.union(base, *tines)], (-0.004, -e, -tb - 0.004),
                     (lh + lbase + lt + 0.004, e, max(lift, bend) + tb + 0.004), voxel_m=0.0008,
                     fillet_m=0.001, params=dict(handle_length_m=lh, n_tines=float(n), tine_length_m=lt))


def ladle(rng: np.random.Generator) -> Blueprint:
    rb = _u(rng, 0.035, 0.05)
    tb = 0.0017
    bowl = S.intersect(S.shell(S.placed(S.ellipsoid((rb, rb, rb * _u(rng, 0.7, 1.0))), (0, 0, rb)), tb),
                       S.half_space((0, 0, 1), rb))
    length = _u(rng, 0.19, 0.27)
    hw, ht = _u(rng, 0.006, 0.009), 0.0022
    rise = _u(rng, 0.05, 0.09)
    k = np.array([0.0, 0.04, 0.12, length])
    bar = S.plate(k, [0.005, hw * 0.8, hw, hw * 1.2], [ht] * 4, thickness_offset_m=[0.0, 0.4 * rise, 0.8 * rise, rise],
                  rounding_m=ht * 0.6)
    handle = S.placed(bar, (-rb + tb, 0, rb - ht), _X_TO_MINUS_X)
    e = rb + tb + 0.005
    return Blueprint(("handle", "bowl"), [handle, bowl], (-rb - length - 0.006, -e, -0.004),
                     (e, e, rb + rise + ht + 0.006), voxel_m=0.0012, fillet_m=0.002,
                     params=dict(bowl_radius_m=rb, handle_length_m=length, rise_m=rise))


def toothbrush(rng: np.random.Generator) -> Blueprint:
    lh = _u(rng, 0.13, 0.155)
    hw, ht = _u(rng, 0.005, 0.007), _u(rng, 0.003, 0.0045)
    handle = S.plate([0.0, 0.5 * lh, 0.85 * lh, lh + 0.003], [hw * 0.9, hw, 0.0032, 0.0038], [ht, ht, 0.0022, 0.0022],
                     thickness_offset_m=[0.0, 0.0, 0.0015, 0.003], rounding_m=0.0015)
    lhd = _u(rng, 0.025, 0.035)
    whd = _u(rng, 0.005, 0.0065)
    head = S.plate([lh, lh + lhd], [whd, whd * 0.9], [0.0025, 0.0025], thickness_offset_m=[0.003, 0.003],
                   rounding_m=0.0015)
    bh = _u(rng, 0.004, 0.006)
    bristles = S.placed(S.box((0.45 * lhd, 0.85 * whd, bh), rounding_m=0.001), (lh + 0.5 * lhd, 0, 0.0055 + bh))
    e = max(hw, whd) + 0.004
    return Blueprint(("handle", "head"), [handle, S.union(head, bristles)], (-0.004, -e, -ht - 0.004),
                     (lh + lhd + 0.004, e, 0.0055 + 2 * bh + 0.004), voxel_m=0.00095, fillet_m=0.0015,
                     params=dict(handle_length_m=lh, head_length_m=lhd, bristle_height_m=2 * bh))


BUILDERS: dict[str, Builder] = {
    "mug": mug, "hammer": hammer, "pan": pan, "knife": knife, "screwdriver": screwdriver,
    "scissors": scissors, "spoon": spoon, "flashlight": flashlight, "bottle": bottle,
    "spatula": spatula, "wrench": wrench, "fork": fork, "ladle": ladle, "toothbrush": toothbrush,
}
