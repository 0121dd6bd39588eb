"""Saving and loading bare networks (SB3's pattern: constructor arguments + state dict), and the
atomic writer every save goes through."""

import inspect
import os
import pathlib

import pytest
import torch

from snn_policy import MDN, SNN, RecurrentSNN
from snn_policy.io import write_atomic

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def networks():
    """One network of each class, with every architecture argument away from its default."""
    torch.manual_seed(0)
    return [
        SNN(3, 2, (6, 5), (0, 2), activation="tanh", output_std=0.3, max_enumeration_bits=4),
        SNN(3, 2, (6, 5), (2, 0), output_std="predicted", log_std_init=-0.5),
        MDN(3, 2, (6,), 3, activation="relu", output_std="learned", log_std_init=-1.0),
        RecurrentSNN(3, 2, (6, 5), (2, 0), activation="tanh", log_std_init=-0.5,
                     recurrent=True, max_enumeration_bits=9),
    ]


@pytest.mark.parametrize("net", networks(), ids=lambda n: type(n).__name__)
def test_save_then_load_gives_the_same_network(net, tmp_path):
    with torch.no_grad():  # move the weights off their initial values
        for p in net.parameters():
            p.add_(0.1 * torch.randn_like(p))
    path = tmp_path / "net.pt"
    net.save(path)
    loaded = type(net).load(path)
    assert loaded._get_constructor_parameters() == net._get_constructor_parameters()
    # Every constructor argument is saved, none by hand.
    assert set(net._get_constructor_parameters()) == set(
        inspect.signature(type(net).__init__).parameters) - {"self"}
    for key, value in net.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key
    assert not loaded.training


def test_loading_another_class_or_file_is_a_clear_error(tmp_path):
    snn = networks()[0]
    snn.save(tmp_path / "snn.pt")
    with pytest.raises(ValueError, match=r"snn.pt holds a SNN, not a MDN; load it with SNN.load"):
        MDN.load(tmp_path / "snn.pt")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a saved snn_policy network"):
        SNN.load(tmp_path / "other.pt")


def test_a_network_that_does_not_keep_its_arguments_cannot_be_saved(tmp_path):
    class Forgetful(SNN):
        def __init__(self, width: int) -> None:
            super().__init__(1, 1, (width,), (1,))

    with pytest.raises(AttributeError, match=r"does not keep its constructor arguments \['width'"):
        Forgetful(3).save(tmp_path / "f.pt")


def test_atomic_write_honours_the_umask_and_leaves_nothing_on_failure(tmp_path):
    path = tmp_path / "out.txt"
    old = os.umask(0o027)
    try:
        write_atomic(path, lambda tmp: pathlib.Path(tmp).write_text("first"))
    finally:
        os.umask(old)
    assert path.read_text() == "first"
    assert oct(path.stat().st_mode & 0o777) == oct(0o640)

    def broken(tmp: str) -> None:
        pathlib.Path(tmp).write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(path, broken)
    assert path.read_text() == "first"
    assert os.listdir(tmp_path) == ["out.txt"]
