"""Fixtures shared by the whole test tree."""

import pytest


@pytest.fixture
def one_torch_thread():
    """Run the test on one torch thread and restore the previous count after it.

    The snn_policy test modules opt in with
    ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``.
    """
    import torch  # here, so that tests that never use torch do not import it

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session", autouse=True)
def temporary_files_under_pytests_basetemp(tmp_path_factory):
    """Point ``tempfile`` (and the ``TMPDIR`` of subprocesses) into pytest's base temp folder.

    SB3's logger ``configure`` makes a folder ``SB3-<date>`` in the temp folder at every
    ``learn``, even when it writes nothing; without this the suite left a thousand or more of
    them in /tmp. pytest keeps only its last few base temp folders, so these go with them.
    """
    import os
    import tempfile

    folder = tmp_path_factory.mktemp("tempfiles")
    previous_dir, previous_env = tempfile.tempdir, os.environ.get("TMPDIR")
    tempfile.tempdir = str(folder)
    os.environ["TMPDIR"] = str(folder)
    yield
    tempfile.tempdir = previous_dir
    if previous_env is None:
        os.environ.pop("TMPDIR", None)
    else:
        os.environ["TMPDIR"] = previous_env
