"""The ``pglab`` command line."""
