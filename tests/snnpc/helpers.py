"""Helpers of the snnpc tests (``from tests.snnpc.helpers import ...``)."""

import os
import tempfile


def read_only_is_enforced() -> bool:
    """Whether this process is refused new files in a read-only folder.

    Root with its capabilities is not (a chmod does not stop it), so the tests that need the
    refusal skip there; root without them (``setpriv --bounding-set=-all``) runs them.
    """
    with tempfile.TemporaryDirectory() as folder:
        os.chmod(folder, 0o555)
        try:
            with open(os.path.join(folder, "probe"), "w"):
                return False
        except PermissionError:
            return True
        finally:
            os.chmod(folder, 0o755)


READ_ONLY_REASON = "this process writes into read-only folders (root)"
