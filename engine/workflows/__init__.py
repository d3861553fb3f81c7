"""Workflows: the chains of engine stages that every front end (CLI, add-on, sample) calls.

Modules are imported on use (this package imports nothing): :mod:`.photos` (image id → photo
file, the one photo loader) and :mod:`.surface` (dense → mesh → UV → texture → export with
named profiles).
"""
