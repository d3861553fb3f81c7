"""``pglab plan``: flight planning."""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from ._common import given


def cmd_plan(a):
    from ..planning.flight_plan import FlightCamera, plan_flight, write_photo_centres_csv
    cam = FlightCamera.from_pixels(a.f_mm, a.width_px, a.height_px, a.pixel_um)
    if a.area:
        xy = [float(v) for v in a.area.split(",")]
        if len(xy) % 2 or len(xy) < 4:
            raise InputError("--area", None, "area", "give X1,Y1,X2,Y2 (rectangle corners) or a polygon X1,Y1,X2,Y2,X3,Y3,…")
        area = np.array(xy).reshape(-1, 2)
        if len(area) == 2:
            (x0, y0), (x1, y1) = area
            area = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    else:
        raise InputError("--area", None, "area", "missing")
    plan = plan_flight(cam, area, scale=a.scale, gsd_m=a.gsd, speed_m_s=a.speed, image_motion_px=a.image_motion_px,
                       **given(forward_overlap=a.p, side_overlap=a.q, terrain_height_m=a.terrain,
                               direction_deg=a.direction))
    print(plan.table())
    if a.out:
        write_photo_centres_csv(plan, a.out)
        print(f"photo centres written to {a.out}")
    return plan.to_dict()


def add_commands(add) -> None:
    p = add("plan", cmd_plan, "flight planning: heights, bases, strips, photo centres, accuracy")
    p.add_argument("--f-mm", type=float, required=True)
    p.add_argument("--width-px", type=int, required=True)
    p.add_argument("--height-px", type=int, required=True)
    p.add_argument("--pixel-um", type=float, required=True)
    p.add_argument("--area", required=True, help="X1,Y1,X2,Y2 rectangle or polygon X1,Y1,…")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--gsd", type=float, help="ground sample distance [m]")
    g.add_argument("--scale", help="photo scale, e.g. 1:10000")
    # default None = plan_flight's own (engine.planning.flight_plan.plan_flight), written there once
    p.add_argument("--p", type=float, default=None, help="forward overlap")
    p.add_argument("--q", type=float, default=None, help="side overlap")
    p.add_argument("--speed", type=float, default=None, help="ground speed [m/s]")
    p.add_argument("--image-motion-px", type=float, default=None, help="allowed image motion [px]")
    p.add_argument("--terrain", type=float, default=None, help="mean terrain height [m]")
    p.add_argument("--direction", type=float, default=None, help="flight direction [deg from X]")
    p.add_argument("--out", help="write the photo centres as images.csv here")
