"""crl.artifacts: the one writer and reader of versioned artifact files, on good, damaged, foreign and future files."""

import pytest
import torch

from crl.artifacts import ArtifactFormat, read_artifact, write_artifact
from crl.checksums import sidecar
from crl.errors import UserError
from crl.nets import ENCODER_FILE, Encoder, EncoderMetadata, EncoderSpec, read_encoder_file

WIDGET = ArtifactFormat("crl-widget", 2, "widget file", "pass the widget.pt that `crl widget` wrote",
                        damaged_hint="make it again")


def test_a_written_file_reads_back_with_its_format_first_and_a_sidecar(tmp_path):
    path = write_artifact(tmp_path / "deep" / "widget.pt", WIDGET, {"weights": torch.arange(3.0), "note": "x"})
    payload = read_artifact(path, WIDGET)
    assert list(payload) == ["format", "version", "weights", "note"]
    assert payload["format"] == "crl-widget" and payload["version"] == 2 and payload["note"] == "x"
    assert torch.equal(payload["weights"], torch.arange(3.0))
    assert sidecar(path).is_file() and not list(path.parent.glob("*.tmp-*"))


def test_a_missing_file_names_itself_and_the_hint(tmp_path):
    with pytest.raises(UserError, match=r"widget file .*nope.pt' does not exist; pass the widget.pt"):
        read_artifact(tmp_path / "nope.pt", WIDGET)


def test_a_damaged_file_fails_its_checksum_before_it_is_unpickled(tmp_path):
    path = write_artifact(tmp_path / "widget.pt", WIDGET, {"weights": torch.zeros(64)})
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(UserError, match="widget file .* is damaged or was not written completely.*; make it again"):
        read_artifact(path, WIDGET)


def test_a_truncated_file_without_sidecar_is_not_ours(tmp_path):
    path = write_artifact(tmp_path / "widget.pt", WIDGET, {"weights": torch.zeros(64)})
    sidecar(path).unlink()
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(UserError, match=r"is not a crl widget file \(\w+\); pass the widget.pt"):
        read_artifact(path, WIDGET)


@pytest.mark.parametrize("payload", [{"state_dict": {}}, {"format": "crl-policy", "version": 2}, [1, 2]])
def test_a_foreign_file_is_refused(tmp_path, payload):
    path = tmp_path / "other.pt"
    torch.save(payload, path)
    with pytest.raises(UserError, match="is not a crl widget file; pass the widget.pt"):
        read_artifact(path, WIDGET)


def test_a_pickled_object_is_never_run(tmp_path):
    path = tmp_path / "pickled.pt"
    torch.save({"format": "crl-widget", "version": 2, "spec": EncoderSpec()}, path)  # a class, not plain data
    with pytest.raises(UserError, match=r"is not a crl widget file \(\w+\)"):
        read_artifact(path, WIDGET)


def test_a_file_of_another_version_names_both_versions(tmp_path):
    future = ArtifactFormat(WIDGET.name, 3, WIDGET.noun, WIDGET.hint)
    path = write_artifact(tmp_path / "widget.pt", future, {})
    with pytest.raises(UserError, match="widget file .* has format version 3; this crl reads version 2"):
        read_artifact(path, WIDGET)


def test_an_encoder_file_written_by_the_earlier_writer_still_reads(tmp_path):
    """The bytes crl wrote before this module: the same dict, saved by hand, metadata a plain dict."""
    encoder = Encoder(EncoderSpec(image_size=32, feature_dim=6))
    path = tmp_path / "encoder.pt"
    stored = {"crl_version": "0.1.0", "objective": "crl", "config": {"seed": 3}, "world_id": "abc", "extra": 1}
    torch.save({"format": "crl-encoder", "version": 1, "spec": encoder.spec.to_dict(),
                "encoder": encoder.state_dict(), "decoder": None, "metadata": stored}, path)
    loaded = read_encoder_file(path)
    assert loaded.metadata == EncoderMetadata(crl_version="0.1.0", objective="crl", config={"seed": 3}, world_id="abc")
    assert ENCODER_FILE.name == "crl-encoder" and ENCODER_FILE.version == 1
