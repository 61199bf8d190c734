"""Optional dependencies: import one, or fail with a message that names the extra to install.

The toolkit's core (prep, train, eval, predict) needs none of these; the notebook, the Rerun viewer
and TensorBoard logging do. Each extra is declared in ``pyproject.toml``.
"""

from __future__ import annotations

import importlib
from types import ModuleType

EXTRAS = {"notebook": "pandas, duckdb, matplotlib, ipykernel", "viewer": "rerun-sdk", "tensorboard": "tensorboard"}
"""Extra name -> the packages it installs (pyproject.toml ``[project.optional-dependencies]``)."""


class MissingExtraError(ImportError):
    """An optional package is not installed; the message says which extra brings it."""


def missing_extra_message(package: str, extra: str, purpose: str) -> str:
    """The one-line message of a missing optional package.

    Args:
        package: the distribution to install, e.g. "rerun-sdk".
        extra: the toolkit extra holding it, e.g. "viewer".
        purpose: what needs it, e.g. "lcps-prep view".
    """
    return (f"{purpose} needs the optional package {package!r}, which is not installed; install the "
            f"'{extra}' extra: pip install 'lcps-toolkit[{extra}]' (in a checkout: pip install -e '.[{extra}]').")


def require(module: str, package: str, extra: str, purpose: str) -> ModuleType:
    """Import ``module`` or raise MissingExtraError naming ``extra``.

    Args:
        module: import name, e.g. "rerun".
        package: distribution name, e.g. "rerun-sdk".
        extra: toolkit extra, one of EXTRAS.
        purpose: what needs it (start of the message).

    Raises:
        MissingExtraError: the module cannot be imported.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(missing_extra_message(package, extra, purpose)) from exc


__all__ = ["EXTRAS", "MissingExtraError", "missing_extra_message", "require"]
