"""Headless OpenGL platform selection (OSMesa by default, EGL on request).

`PYOPENGL_PLATFORM` must be set before anything imports OpenGL; `configure_gl` does that
unless the user already set it, and `check_gl` turns a failed context into one clear error
that names the Debian package to install.
"""

from __future__ import annotations

import os
import sys

from simloc.errors import GLUnavailableError

PLATFORMS = ("osmesa", "egl")
DEBIAN_PACKAGES = {"osmesa": "libosmesa6", "egl": "libegl1 libegl-mesa0"}


def configure_gl(platform: str | None = None) -> str:
    """Choose the GL platform: `platform` if given, else $PYOPENGL_PLATFORM, else 'osmesa'.

    Must run before OpenGL is imported in this process; returns the platform in use.
    """
    if platform is not None and platform not in PLATFORMS:
        raise GLUnavailableError(f"unknown GL platform {platform!r}; choose one of {', '.join(PLATFORMS)}")
    env = os.environ.get("PYOPENGL_PLATFORM")
    if platform is None and env and env not in PLATFORMS:
        raise GLUnavailableError(
            f"PYOPENGL_PLATFORM={env} is not a headless platform simloc supports; use osmesa or egl"
        )
    chosen = platform or env or "osmesa"
    if "OpenGL" in sys.modules and env != chosen:
        raise GLUnavailableError(
            f"OpenGL was imported before the GL platform was chosen (PYOPENGL_PLATFORM={env!r}, wanted "
            f"{chosen!r}); set PYOPENGL_PLATFORM={chosen} in the environment"
        )
    os.environ["PYOPENGL_PLATFORM"] = chosen
    return chosen


def gl_error(platform: str, cause: BaseException) -> GLUnavailableError:
    pkg = DEBIAN_PACKAGES.get(platform, "libosmesa6")
    other = "egl" if platform == "osmesa" else "osmesa"
    return GLUnavailableError(
        f"cannot create a headless OpenGL context with {platform} ({type(cause).__name__}: {cause}). "
        f"Install the Debian package(s) {pkg} (sudo apt-get install {pkg}; `make` does this), "
        f"or try --gl {other}."
    )
