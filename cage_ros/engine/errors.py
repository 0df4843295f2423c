"""
The one base of cage_ros's user-facing errors: ``except CageError`` catches them all.

Every error that cage_ros raises for bad input or a refused request — a hand, a shape, a
query, a scene, a bag, a parameter, … — is a :class:`CageError` (as every tf2 lookup
error is a ``TransformException``).  The subclasses keep their names, and those that were
``ValueError`` still are, so existing ``except`` clauses keep working.  (In the engine, the
lowest layer, so that every layer can use it.)
"""


class CageError(Exception):
    """Base of cage_ros's user-facing errors; ``str()`` says what and why in one line."""


def one_line(message) -> str:
    """
    ``message`` on one line.

    Its lines stripped and joined by spaces, blank ones dropped (wrapped library messages,
    multi-line reasons).
    """
    lines = [line.strip() for line in str(message).splitlines()]
    return ' '.join(line for line in lines if line)


class OneLineError(CageError):
    """A :class:`CageError` whose message is always one line (:func:`one_line`)."""

    def __init__(self, message='', *args):
        super().__init__(one_line(message), *args)
