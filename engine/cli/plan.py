"""``pglab plan``: flight planning."""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from ._common import (FINITE, FRACTION, POSITIVE, POSITIVE_INT, arg_error, given, guard_outputs, integer, real_list,
                      stage_error, text)

#: field of a flight-planning error → its flag
_FLAGS = {"gsd_m": "--gsd", "scale": "--scale", "forward_overlap": "--p", "side_overlap": "--q", "speed_m_s": "--speed",
          "image_motion_px": "--image-motion-px", "terrain_height_m": "--terrain", "direction_deg": "--direction",
          "max_images": "--max-images", "f_mm": "--f-mm", "pixel_size_um": "--pixel-um",
          "pixel_size_mm": "--pixel-um", "width_px": "--width-px", "height_px": "--height-px",
          "sensor_width_mm": "--width-px", "sensor_height_mm": "--height-px", "area": "--area"}


def _area(xy):
    """``--area``: a rectangle X1,Y1,X2,Y2 (corners) or a polygon X1,Y1,X2,Y2,X3,Y3,… as (M, 2)."""
    if len(xy) % 2 or len(xy) < 4:
        raise arg_error("--area", "give X1,Y1,X2,Y2 (rectangle corners) or a polygon X1,Y1,X2,Y2,X3,Y3,…")
    area = np.array(xy).reshape(-1, 2)
    if len(area) == 2:
        (x0, y0), (x1, y1) = area
        area = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    return area


def cmd_plan(a):
    from ..planning.flight_plan import FlightCamera, plan_flight, write_photo_centres_csv
    guard_outputs(a, files=[(a.out, "--out")])
    try:
        cam = FlightCamera.from_pixels(a.f_mm, a.width_px, a.height_px, a.pixel_um)
        plan = plan_flight(cam, _area(a.area), scale=a.scale, gsd_m=a.gsd, speed_m_s=a.speed,
                           image_motion_px=a.image_motion_px, max_images=a.max_images,
                           **given(forward_overlap=a.p, side_overlap=a.q, terrain_height_m=a.terrain,
                                   direction_deg=a.direction))
    except InputError as e:
        raise stage_error(e, _FLAGS, owners=("<input>",)) from None
    print(plan.table())
    if a.out:
        write_photo_centres_csv(plan, a.out)
        print(f"photo centres written to {a.out}")
    return plan.to_dict()


def add_commands(add) -> None:
    from ..planning.flight_plan import MAX_IMAGES
    p = add("plan", cmd_plan, "flight planning: heights, bases, strips, photo centres, accuracy")
    p.add_argument("--f-mm", type=POSITIVE, required=True)
    p.add_argument("--width-px", type=POSITIVE_INT, required=True)
    p.add_argument("--height-px", type=POSITIVE_INT, required=True)
    p.add_argument("--pixel-um", type=POSITIVE, required=True)
    p.add_argument("--area", required=True, type=real_list(), help="X1,Y1,X2,Y2 rectangle or polygon X1,Y1,…")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--gsd", type=POSITIVE, help="ground sample distance [m]")
    g.add_argument("--scale", type=text, help="photo scale, e.g. 1:10000")
    # default None = plan_flight's own (engine.planning.flight_plan.plan_flight), written there once
    p.add_argument("--p", type=FRACTION, default=None, help="forward overlap, in [0, 1)")
    p.add_argument("--q", type=FRACTION, default=None, help="side overlap, in [0, 1)")
    p.add_argument("--speed", type=POSITIVE, default=None, help="ground speed [m/s]")
    p.add_argument("--image-motion-px", type=POSITIVE, default=None, help="allowed image motion [px]")
    p.add_argument("--terrain", type=FINITE, default=None, help="mean terrain height [m]")
    p.add_argument("--direction", type=FINITE, default=None, help="flight direction [deg from X]")
    p.add_argument("--max-images", type=integer(1), default=MAX_IMAGES,
                   help=f"largest number of photos planned; a larger block is refused before anything is "
                        f"computed (default {MAX_IMAGES})")
    p.add_argument("--out", help="write the photo centres as images.csv here")
