"""Shard writer and reader: round trip, atomicity, determinism, stock-tool readability."""

from __future__ import annotations

import pickle
import shutil
import subprocess

import h5py
import numpy as np
import pytest

from labels.quadtree import decode_quadtree
from pipeline.base.io_utils import sha256_file
from pipeline.shards.store import (
    ShardError, ShardReader, ShardWriter, encode_frame, index_entry, read_index, shard_status, write_index,
)
from tests._labels_helpers import make_labelled_frame

ATTRS = {"config": {"a": 1}, "config_hash": "abc", "manifest_hash": "def", "depth_backend": "gt"}


def write_shard(path, seeds, store_depth=False, image_gzip=None):
    frames = [make_labelled_frame(s, depth=store_depth) for s in seeds]
    with ShardWriter(path, height=64, width=96, num_levels=6, attrs=ATTRS, store_depth=store_depth,
                     image_gzip=image_gzip) as w:
        for frame in frames:
            w.add(frame)
    return frames


@pytest.mark.parametrize("image_gzip", [None, 1])
def test_round_trip(tmp_path, image_gzip):
    path = tmp_path / "shard-00000.h5"
    frames = write_shard(path, range(5), store_depth=True, image_gzip=image_gzip)
    reader = ShardReader(path)
    assert len(reader) == 5
    assert reader.frame_ids == [f.frame_id for f in frames]
    attrs = reader.attrs
    assert attrs["complete"] == 1 and attrs["schema_version"] == 1 and attrs["config"] == {"a": 1}
    assert attrs["class_names"] == ["ground", "close", "middle", "far"] and attrs["image_width"] == 96
    for i, frame in enumerate(frames):
        np.testing.assert_array_equal(reader.read_image(i), frame.image)
        np.testing.assert_array_equal(reader.read_label(i), frame.label)
        np.testing.assert_allclose(reader.read_depth(i), frame.depth, rtol=1e-3, atol=0.05)
        levels = reader.read_levels(i)
        assert [lv.level for lv in levels] == [5, 4, 3, 2, 1, 0]
        for got, want in zip(levels, frame.levels):
            np.testing.assert_array_equal(got.yx, want.yx)
            np.testing.assert_array_equal(got.value, want.value)
        np.testing.assert_array_equal(decode_quadtree(levels, 64, 96)[frame.label != 255],
                                      frame.label[frame.label != 255])
        meta = reader.read_meta(i)
        assert meta["frame_id"] == frame.frame_id and meta["split"] == frame.split
        np.testing.assert_array_equal(meta["crop"], frame.crop)
        assert meta["ground_source"] == frame.ground_source
    table = reader.frame_table()
    assert list(table["frame_id"]) == [f.frame_id for f in frames]
    assert (table[[c for c in table if c.startswith("leaf_area_")]].sum(axis=1) == 64 * 96).all()
    assert table["count_ignore"].tolist() == [int((f.label == 255).sum()) for f in frames]
    assert table["nodes_q5"].tolist() == [6] * 5
    with pytest.raises(IndexError, match="out of range"):
        reader.read_label(5)


def _datasets(path):
    with h5py.File(path, "r") as f:
        names = []
        f.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None)
    return names


@pytest.mark.parametrize("image_gzip", [None, 1])
def test_every_dataset_uses_only_stock_filters(tmp_path, image_gzip):
    path = tmp_path / "s.h5"
    write_shard(path, range(2), store_depth=True, image_gzip=image_gzip)
    names = _datasets(path)
    assert "quadtree/q0/offsets" in names and "level_leaf_area" in names and "image" in names
    with h5py.File(path, "r") as f:
        for name in names:
            ds = f[name]
            assert ds.fletcher32 and ds.chunks is not None, name
            if name == "image" and image_gzip is None:  # stored: the checksum filter alone
                assert ds.compression is None and not ds.shuffle, name
            else:
                assert ds.compression == "gzip" and ds.shuffle, name
        assert f["image"].compression_opts == image_gzip


def test_image_encoded_for_another_level_is_refused(tmp_path):
    frame = encode_frame(make_labelled_frame(0), store_depth=False, image_gzip=1)
    with pytest.raises(ShardError, match="image encoded with gzip 1, the shard's /image has gzip None"):
        with ShardWriter(tmp_path / "s.h5", height=64, width=96, num_levels=6, attrs=ATTRS) as w:
            w.add(frame)
    with pytest.raises(ShardError, match="image gzip level 0: must be 1..9"):
        ShardWriter(tmp_path / "s.h5", height=64, width=96, num_levels=6, attrs=ATTRS, image_gzip=0)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(shutil.which("h5ls") is None or shutil.which("h5dump") is None,
                    reason="h5ls / h5dump (hdf5-tools) are not installed")
@pytest.mark.parametrize("image_gzip", [None, 1])
def test_stock_tools_read_every_dataset(tmp_path, image_gzip):
    path = tmp_path / "s.h5"
    write_shard(path, range(3), store_depth=True, image_gzip=image_gzip)
    done = subprocess.run(["h5ls", "-r", str(path)], capture_output=True, text=True)
    assert done.returncode == 0 and not done.stderr, done.stderr
    names = _datasets(path)
    for name in names:
        assert f"/{name} " in done.stdout, name
    # h5dump decodes every dataset (deflate and the fletcher32 checksums we computed) and gives
    # the same bytes as h5py.
    with h5py.File(path, "r") as f:
        for name in names:
            out = tmp_path / "dump.bin"
            done = subprocess.run(["h5dump", "-d", f"/{name}", "-b", "NATIVE", "-o", str(out), str(path)],
                                  capture_output=True, text=True)
            assert done.returncode == 0 and not done.stderr, (name, done.stderr)
            data = f[name][()]
            if data.dtype == np.float16:  # h5dump writes half floats as native floats
                data = data.astype(np.float32)
            assert out.read_bytes() == data.tobytes(), name


def test_same_frames_give_identical_files(tmp_path):
    write_shard(tmp_path / "a.h5", range(4))
    write_shard(tmp_path / "b.h5", range(4))
    assert sha256_file(tmp_path / "a.h5") == sha256_file(tmp_path / "b.h5")


def test_failed_write_leaves_nothing(tmp_path):
    path = tmp_path / "shard-00000.h5"
    with pytest.raises(RuntimeError):
        with ShardWriter(path, height=64, width=96, num_levels=6, attrs=ATTRS) as w:
            w.add(make_labelled_frame(0))
            raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []


def test_wrong_size_frame_is_refused(tmp_path):
    with pytest.raises(ShardError, match="do not match the shard size"):
        with ShardWriter(tmp_path / "s.h5", height=32, width=96, num_levels=6, attrs=ATTRS) as w:
            w.add(make_labelled_frame(0))


def test_incomplete_shard_is_refused(tmp_path):
    path = tmp_path / "s.h5"
    with h5py.File(path, "w") as f:
        f.attrs["schema_version"] = 1
    with pytest.raises(ShardError, match="incomplete"):
        len(ShardReader(path))
    assert shard_status(path) is None
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    assert shard_status(tmp_path / "junk.h5") is None


def test_reader_pickles_without_its_handle(tmp_path):
    path = tmp_path / "s.h5"
    write_shard(path, range(2))
    reader = ShardReader(path)
    assert len(reader) == 2  # opens the file
    clone = pickle.loads(pickle.dumps(reader))
    np.testing.assert_array_equal(clone.read_label(1), reader.read_label(1))


def test_empty_shard(tmp_path):
    path = tmp_path / "s.h5"
    write_shard(path, [])
    reader = ShardReader(path)
    assert len(reader) == 0 and reader.frame_ids == [] and len(reader.frame_table()) == 0


def test_index_round_trip(tmp_path):
    path = tmp_path / "shard-00000.h5"
    write_shard(path, range(3))
    entry = index_entry(path)
    assert entry["frames"] == 3 and entry["splits"] == {"train": 2, "val": 1}
    write_index(tmp_path, {"schema_version": 1, "shards": [entry]})
    assert read_index(tmp_path)["shards"][0]["sha256"] == sha256_file(path)
    with pytest.raises(ShardError, match="no index"):
        read_index(tmp_path / "nowhere")


# Odd byte counts, one block of the blocked sum, block boundaries and a many-block image chunk.
@pytest.mark.parametrize("shape", [(1, 3, 5), (1, 7), (1, 64, 96), (1, 8192), (1, 8195), (1, 176, 608, 3)])
@pytest.mark.parametrize("fill", ["random", "zeros", "ones"])
def test_fletcher32_matches_hdf5(tmp_path, shape, fill):
    from pipeline.shards.codec import fletcher32

    data = {"random": np.random.default_rng(1).integers(0, 256, shape, dtype=np.uint8),
            "zeros": np.zeros(shape, np.uint8), "ones": np.full(shape, 255, np.uint8)}[fill]
    with h5py.File(tmp_path / "f.h5", "w") as f:
        ds = f.create_dataset("d", data=data, chunks=shape, fletcher32=True)
        _, stored = ds.id.read_direct_chunk((0,) * len(shape))
    assert int.from_bytes(stored[-4:], "little") == fletcher32(data.tobytes())


def test_encoded_chunks_decode_through_hdf5(tmp_path):
    from pipeline.shards.codec import encode_chunk

    depth = np.random.default_rng(2).uniform(0, 80, (1, 16, 32)).astype(np.float16)
    with h5py.File(tmp_path / "c.h5", "w") as f:
        ds = f.create_dataset("depth", shape=depth.shape, dtype=np.float16, chunks=depth.shape,
                              compression="gzip", compression_opts=6, shuffle=True, fletcher32=True)
        ds.id.write_direct_chunk((0, 0, 0), encode_chunk(depth[0], 6))
        np.testing.assert_array_equal(ds[()], depth)
        corrupt = bytearray(encode_chunk(depth[0], 6))
        corrupt[-1] ^= 0xFF
        ds.id.write_direct_chunk((0, 0, 0), bytes(corrupt))
        with pytest.raises(OSError):  # HDF5 checks the checksum we wrote
            ds[()]


def test_stored_chunks_decode_through_hdf5(tmp_path):
    """The image's encoding without deflate: raw bytes + our checksum, under fletcher32 alone."""
    from pipeline.shards.codec import encode_chunk

    image = np.random.default_rng(3).integers(0, 256, (1, 40, 56, 3), dtype=np.uint8)
    with h5py.File(tmp_path / "i.h5", "w") as f:
        ds = f.create_dataset("image", shape=image.shape, dtype=np.uint8, chunks=image.shape, fletcher32=True)
        ds.id.write_direct_chunk((0, 0, 0, 0), encode_chunk(image[0], None))
        np.testing.assert_array_equal(ds[()], image)
        corrupt = bytearray(encode_chunk(image[0], None))
        corrupt[100] ^= 0x01
        ds.id.write_direct_chunk((0, 0, 0, 0), bytes(corrupt))
        with pytest.raises(OSError):
            ds[()]


def test_error_while_closing_leaves_nothing(tmp_path, monkeypatch):
    path = tmp_path / "shard-00000.h5"
    writer = ShardWriter(path, height=64, width=96, num_levels=6, attrs=ATTRS)

    def broken() -> None:
        raise ShardError("disk full (test)")

    monkeypatch.setattr(writer, "_write_attrs", broken)
    with pytest.raises(ShardError, match="disk full"):
        with writer:
            writer.add(make_labelled_frame(0))
    assert list(tmp_path.iterdir()) == []
