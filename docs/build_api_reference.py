"""Build the API reference of lcer from its docstrings with pdoc, warnings as errors.

    python docs/build_api_reference.py [--out docs/api]

pdoc (not Sphinx or mkdocs): it reads the docstrings and type hints as they are, needs no
configuration or extra source files, and any docstring or annotation it cannot resolve is a
warning that this script turns into an error (CI runs it). Every module of the package is
documented, including those a package's ``__all__`` leaves out.
"""

from __future__ import annotations

import argparse
import pkgutil
import warnings
from pathlib import Path


def modules() -> list[str]:
    import lcer

    names = ["lcer"]
    for info in pkgutil.walk_packages(lcer.__path__, prefix="lcer."):
        if not info.ispkg and not info.name.endswith("__main__"):
            names.append(info.name)
    return sorted(names)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="docs/api", help="folder for the HTML pages")
    args = parser.parse_args()
    warnings.simplefilter("ignore", DeprecationWarning)  # third-party import noise
    warnings.simplefilter("error", UserWarning)  # pdoc's own warnings
    import pdoc

    names = modules()
    pdoc.pdoc(*names, output_directory=Path(args.out))
    print(f"API reference of {len(names)} modules written to {args.out}")


if __name__ == "__main__":
    main()
