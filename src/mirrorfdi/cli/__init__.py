"""The ``mirrorfdi`` command line. `main` enables float64 before anything else runs."""


def main() -> None:
    """Console entry point."""
    from .._core.precision import enable_x64

    enable_x64()
    from ._app import run

    run()
