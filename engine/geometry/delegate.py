"""Read-only properties that forward to an attribute's attribute (results that expose the
statistics of the transformation they hold, windows that expose their grid)."""
from __future__ import annotations

__all__ = ["delegated"]


def delegated(owner: str, name: str, doc: str = "") -> property:
    """A read-only property giving ``self.<owner>.<name>``.

    Parameters
    ----------
    owner : str
        Attribute of the instance that holds the value (e.g. ``"transform"``).
    name : str
        Attribute of that object.
    doc : str
        The property's docstring (default ``"<owner>.<name>"``).
    """
    def get(self):
        return getattr(getattr(self, owner), name)

    return property(get, doc=doc or f"``{owner}.{name}``")
