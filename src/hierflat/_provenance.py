"""What code is loaded: a module's source digest taken when the module is imported.

The kernel cache keys generated code by the code that generated it.  Reading a module's
file when a key is needed would hash what is on disk *then*: after an upgrade (or an edit)
while a process runs, that process would file text from its old generator under the new
generator's key, and every later process would load it.  Each generator module therefore
records the digest of its own file as it is imported (:func:`import_digest`), and the key is
made from those.
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def import_digest(file: str | None) -> str:
    """SHA-256 of the module file ``file`` (a module's ``__file__``), to be called at its import.

    A module without a readable source file (a frozen application, an archive) gets a digest of its
    own for this process: its kernels are then never shared with another process through the cache
    (compiled again, never stale).
    """
    try:
        return hashlib.sha256(Path(file).read_bytes()).hexdigest()
    except (OSError, TypeError):
        import uuid

        return "unreadable-" + uuid.uuid4().hex
