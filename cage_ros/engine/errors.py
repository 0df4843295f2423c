"""The one base of cage_ros's user-facing errors: ``except CageError`` catches them all.

Every error that cage_ros raises for bad input or a refused request — a hand, a shape, a
query, a scene, a bag, a parameter, … — is a :class:`CageError` (as every tf2 lookup
error is a ``TransformException``).  The subclasses keep their names, and those that were
``ValueError`` still are, so existing ``except`` clauses keep working.  (In the engine, the
lowest layer, so that every layer can use it.)
"""


class CageError(Exception):
    """Base of cage_ros's user-facing errors; ``str()`` says what and why in one line."""
