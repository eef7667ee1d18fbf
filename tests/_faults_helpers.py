"""Helpers of the fault tests: 'failed in one line' checks and damaging a checkpoint or shard file."""

from __future__ import annotations

import torch


def one_line_error(result, *fragments: str, code: int = 1) -> str:
    """The CliRunner `result` failed with exit `code` and one click error line (no traceback)
    holding every fragment; returns that line."""
    assert result.exit_code == code, result.output
    assert isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output, result.output
    error = [line for line in result.output.splitlines() if line.startswith("Error:")]
    assert len(error) == 1, result.output
    for fragment in fragments:
        assert fragment in error[0], error[0]
    return error[0]


def flip_tensor_byte(path, tensor: torch.Tensor) -> None:
    """Flip one bit inside `tensor`'s stored bytes in the checkpoint file at `path` (torch's zip
    stores tensor records uncompressed, so the bytes are found as they are in memory)."""
    data = bytearray(path.read_bytes())
    raw = tensor.detach().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes()
    at = data.find(raw[:256])
    assert at >= 0, "tensor bytes not found in the file"
    data[at + 100] ^= 0x01
    path.write_bytes(bytes(data))


def flip_chunk_byte(path, dataset: str, chunk: int = 0) -> None:
    """Flip one bit in the middle of stored chunk `chunk` of HDF5 `dataset` in the file at `path`
    (what fletcher32 must catch)."""
    import h5py

    with h5py.File(path, "r") as f:
        info = f[dataset].id.get_chunk_info(chunk)
    data = bytearray(path.read_bytes())
    data[info.byte_offset + info.size // 2] ^= 0x10
    path.write_bytes(bytes(data))
