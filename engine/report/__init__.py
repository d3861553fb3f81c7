"""Reports: text tables, the HTML/PDF adjustment report and its plots."""
