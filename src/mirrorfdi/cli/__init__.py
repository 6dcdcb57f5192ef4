"""The ``mirrorfdi`` command line. `main` enables float64 before anything else runs, and
keeps XLA's compilations on disk between commands (`compilation_cache_dir`)."""

from .._core.compilation import compilation_cache_dir as compilation_cache_dir


def main() -> None:
    """Console entry point."""
    from .._core.compilation import configure_process

    configure_process()
    from ._app import run

    run()
