"""Errors raised by mirrorfdi. Each subclasses the builtin a user would catch."""


class ShapeError(ValueError):
    """An array or a model function has the wrong shape.

    The message names the quantity, the expected shape and the shape that came.
    """


class DivergenceError(RuntimeError):
    """A simulation or an estimator produced non-finite or exploding values."""


class ConfigurationError(ValueError):
    """Arguments that are individually valid but do not fit together."""


def shape_error(what: str, expected: tuple, actual: tuple) -> ShapeError:
    """Build the standard message: ``what`` must have shape ``expected``, got ``actual``."""
    return ShapeError(f"{what} must have shape {tuple(expected)}, got shape {tuple(actual)}.")
