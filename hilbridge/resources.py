"""Files shipped inside the package (the EDS, the bundled configs), as real filesystem paths.

Found through ``importlib.resources`` so that they are where the package is, whether it runs from
the checkout, an editable install or a regular install in another environment; never through a
path relative to a source file. Callers get a ``pathlib.Path`` because canopen's EDS reader and
the URDF loader want a file name.
"""

from __future__ import annotations

import atexit
import contextlib
import importlib.resources
from pathlib import Path

# Resources of a package imported from a zip archive are no files; ``as_file`` extracts them to a
# temporary file that must outlive every caller, so the extraction is kept until the interpreter
# exits. For packages on the filesystem (every ordinary install) nothing is extracted.
_extracted = contextlib.ExitStack()
atexit.register(_extracted.close)


def package_path(package: str, *parts: str) -> Path:
    """The filesystem path of ``parts`` inside ``package`` (e.g. ``"hilbridge.protocol", "eds", "x.eds"``)."""
    resource = importlib.resources.files(package).joinpath(*parts)
    if isinstance(resource, Path):
        return resource
    return _extracted.enter_context(importlib.resources.as_file(resource))
