"""Orthophotos: the indirect method, mosaics, true orthophotos, plane orthos, photoplans."""
