"""Structure from motion (pycolmap) and georeferencing to control or GNSS."""
