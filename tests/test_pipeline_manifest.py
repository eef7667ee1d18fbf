"""Data manifests: determinism, drive-disjoint splits, split files, hashes, refusals."""

from __future__ import annotations

import hashlib
import json

import pandas as pd
import pytest

from pipeline.base.io_utils import canonical_json
from pipeline.inputs.manifest import (COLUMNS, MAGIC, Manifest, ManifestConfig, ManifestError, build_manifest,
                               manifest_or_root, read_manifest, sidecar_path, write_manifest)
from pipeline.inputs.splits import assign_splits

from _foundation_helpers import copy_root, make_root, run_cli


@pytest.fixture(scope="module")
def raw_root(tmp_path_factory):
    return make_root(tmp_path_factory.mktemp("manifest") / "raw", "raw", frames=12, seed=2, drives=6,
                     width=64, height=32)


def test_manifest_is_deterministic(raw_root, tmp_path):
    for name in ("a.csv", "b.csv"):
        assert run_cli("manifest", raw_root, "-o", tmp_path / name).exit_code == 0
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert (tmp_path / "a.csv.qseg.json").read_bytes() == (tmp_path / "b.csv.qseg.json").read_bytes()
    other = run_cli("manifest", raw_root, "-o", tmp_path / "c.csv", "--seed", 1, "--json")
    assert json.loads(other.output)["content_hash"] != read_manifest(tmp_path / "a.csv").content_hash


def test_splits_are_drive_disjoint(raw_root, tmp_path):
    result = run_cli("manifest", raw_root, "-o", tmp_path / "m.csv", "--val-ratio", 0.2, "--test-ratio", 0.2)
    assert result.exit_code == 0, result.output
    rows = read_manifest(tmp_path / "m.csv").rows
    assert len(rows) == 12 and set(rows["split"]) == {"train", "val", "test"}
    assert (rows.groupby("drive")["split"].nunique() == 1).all()


def test_assign_splits_depends_on_names_not_order():
    drives = {f"d{i}": 10 + i for i in range(20)}
    a = assign_splits(drives, 0.1, 0.2, seed=0)
    b = assign_splits(dict(reversed(list(drives.items()))), 0.1, 0.2, seed=0)
    assert a == b
    frames = {s: sum(n for d, n in drives.items() if a[d] == s) for s in ("train", "val", "test")}
    total = sum(drives.values())
    assert abs(frames["val"] / total - 0.1) < 0.06 and abs(frames["test"] / total - 0.2) < 0.06
    assert assign_splits(drives, 0.1, 0.2, seed=1) != a
    assert set(assign_splits({"only": 5}, 0.1, 0.1, 0).values()) == {"train"}


def test_manifest_columns_and_roundtrip(raw_root, tmp_path):
    assert run_cli("manifest", raw_root, "-o", tmp_path / "m.csv").exit_code == 0
    manifest = read_manifest(tmp_path / "m.csv")
    for column in ("frame_id", "layout", "split", "date", "drive", "frame", "left", "right", "calib", "gt",
                   "width", "height", "fx", "baseline", "has_gt"):
        assert column in manifest.rows.columns
    row = manifest.rows.iloc[0]
    assert row["frame"] == "0000000000" and row["date"] == "2011_09_26" and bool(row["has_gt"])
    assert manifest.meta["root"] == str(raw_root.resolve())
    frame = manifest.load_frame(3)
    assert frame.frame_id == manifest.rows.iloc[3]["frame_id"] and frame.gt_disparity is not None
    on_the_fly = manifest_or_root(raw_root)
    assert on_the_fly.content_hash == manifest.content_hash
    assert manifest_or_root(tmp_path / "m.csv").content_hash == manifest.content_hash


def test_stock_csv_readers_read_the_manifest(raw_root, tmp_path):
    result = run_cli("manifest", raw_root, "-o", tmp_path / "m.csv")
    assert result.exit_code == 0 and "m.csv.qseg.json" in result.output, result.output
    table = pd.read_csv(tmp_path / "m.csv")  # default options: the header is the first line
    assert list(table.columns) == COLUMNS and len(table) == 12
    assert table["width"].dtype.kind == "i" and table["fx"].dtype.kind == "f"
    assert table["frame_id"].tolist() == read_manifest(tmp_path / "m.csv").rows["frame_id"].tolist()
    meta = json.loads(sidecar_path(tmp_path / "m.csv").read_text())
    assert (meta["format"], meta["version"], meta["num_frames"]) == ("qseg-manifest", 3, 12)
    assert meta["root"] == str(raw_root.resolve())


@pytest.mark.parametrize("name, old, new", [
    ("m.csv", ",train,", ",val,"),
    ("m.csv.qseg.json", '"seed": 0', '"seed": 5')], ids=["csv-split", "sidecar-seed"])  # the sidecar alone
def test_edited_manifest_is_refused(raw_root, tmp_path, name, old, new):
    assert run_cli("manifest", raw_root, "-o", tmp_path / "m.csv").exit_code == 0
    read_manifest(tmp_path / "m.csv")  # unedited, it reads
    text = (tmp_path / name).read_text()
    assert old in text
    (tmp_path / name).write_text(text.replace(old, new, 1))
    with pytest.raises(ManifestError, match="content hash mismatch: m.csv or m.csv.qseg.json was edited"):
        read_manifest(tmp_path / "m.csv")


def test_manifest_without_sidecar_is_refused(raw_root, tmp_path):
    assert run_cli("manifest", raw_root, "-o", tmp_path / "m.csv").exit_code == 0
    (tmp_path / "m.csv.qseg.json").unlink()
    with pytest.raises(ManifestError, match=r"m\.csv\.qseg\.json: manifest sidecar not found .*m\.csv") as err:
        read_manifest(tmp_path / "m.csv")
    assert "\n" not in str(err.value)
    result = run_cli("labels", tmp_path / "m.csv", "--out", tmp_path / "out", "--depth", "gt")
    assert result.exit_code == 1 and "m.csv.qseg.json: manifest sidecar not found" in result.output
    assert "Traceback" not in result.output


def test_a_foreign_sidecar_is_refused(tmp_path):
    (tmp_path / "plain.csv").write_text("frame_id,layout\nx,raw\n")
    (tmp_path / "plain.json").write_text('{"other": "tool"}')
    with pytest.raises(ManifestError, match="plain.json: not a qseg manifest sidecar"):
        read_manifest(tmp_path / "plain.csv")


def test_a_manifest_named_like_a_sidecar_is_refused(raw_root, tmp_path):
    with pytest.raises(ManifestError, match="must not end in .qseg.json"):
        write_manifest(build_manifest(raw_root), tmp_path / "m.csv.qseg.json")
    write_manifest(build_manifest(raw_root), tmp_path / "m.json")  # its sidecar: m.json.qseg.json
    assert read_manifest(tmp_path / "m.json").rows["frame_id"].size == 12


def test_manifests_of_one_stem_keep_their_own_sidecars(raw_root, tmp_path):
    # Issue 21 item 4: `-o m.txt` wrote m.json over m.csv's sidecar; m.csv was then refused.
    assert run_cli("manifest", raw_root, "-o", tmp_path / "m.csv").exit_code == 0
    assert run_cli("manifest", raw_root, "-o", tmp_path / "m.txt", "--seed", 4).exit_code == 0
    assert read_manifest(tmp_path / "m.csv").content_hash != read_manifest(tmp_path / "m.txt").content_hash


def test_a_json_report_named_after_the_manifest_does_not_clobber_its_sidecar(raw_root, tmp_path):
    # Issue 22: `stereonet eval X.csv --json > X.json` emptied X.json, the sidecar, before reading it.
    assert run_cli("manifest", raw_root, "-o", tmp_path / "X.csv").exit_code == 0
    expected = read_manifest(tmp_path / "X.csv").content_hash
    (tmp_path / "X.json").write_text("")  # what the shell's `> X.json` does first
    assert read_manifest(tmp_path / "X.csv").content_hash == expected


def test_a_sidecar_of_the_old_name_is_still_read(raw_root, tmp_path):
    assert run_cli("manifest", raw_root, "-o", tmp_path / "m.csv").exit_code == 0
    expected = read_manifest(tmp_path / "m.csv").content_hash
    (tmp_path / "m.csv.qseg.json").rename(tmp_path / "m.json")  # as written before the rename
    assert read_manifest(tmp_path / "m.csv").content_hash == expected
    with pytest.raises(ManifestError, match="m.json: this is a manifest sidecar; give its CSV"):
        read_manifest(tmp_path / "m.json")


def test_a_copied_root_gives_the_same_hash(raw_root, tmp_path):
    """Issue 22: the hash covered the absolute root, so a moved root could not reproduce it.  Each
    copy lacks one right image, so its skip reason names a file by its absolute path too."""
    hashes, roots = [], []
    for where in (tmp_path / "a" / "kitti", tmp_path / "elsewhere" / "deeper" / "copy-of-kitti"):
        root = copy_root(raw_root, where)
        next(root.rglob("image_03/data/*.png")).unlink()
        assert run_cli("manifest", root, "-o", tmp_path / f"{len(hashes)}.csv").exit_code == 0
        manifest = read_manifest(tmp_path / f"{len(hashes)}.csv")
        assert str(root.resolve()) in manifest.meta["skipped"][0][1]
        hashes.append(manifest.content_hash)
        roots.append(manifest.root)
    assert hashes[0] == hashes[1] == build_manifest(tmp_path / "a" / "kitti").content_hash and roots[0] != roots[1]
    assert hashes[0] != build_manifest(raw_root).content_hash  # the frames it lists still count


def test_pointing_the_sidecar_at_a_moved_root_keeps_the_hash(raw_root, tmp_path):
    """Where the root lies is not what the hash identifies (the rows' paths are relative to it)."""
    assert run_cli("manifest", raw_root, "-o", tmp_path / "m.csv").exit_code == 0
    moved = copy_root(raw_root, tmp_path / "moved")
    side = sidecar_path(tmp_path / "m.csv")
    side.write_text(side.read_text().replace(str(raw_root.resolve()), str(moved), 1))
    manifest = read_manifest(tmp_path / "m.csv")
    assert manifest.root == moved and manifest.content_hash == build_manifest(raw_root).content_hash


def test_a_version_2_sidecar_keeps_its_stored_hash(raw_root, tmp_path):
    """Written before the hash left the root out: read with the hash it was written with (shards
    labelled from it still resume), edits still refused; rewriting it gives version 3."""
    write_manifest(build_manifest(raw_root), tmp_path / "m.csv")
    side, body = sidecar_path(tmp_path / "m.csv"), (tmp_path / "m.csv").read_text()
    meta = {k: v for k, v in json.loads(side.read_text()).items() if k != "content_hash"}
    meta["version"] = 2
    old_hash = hashlib.sha256((canonical_json(meta) + "\n" + body).encode()).hexdigest()
    side.write_text(json.dumps({**meta, "content_hash": old_hash}))
    old = read_manifest(tmp_path / "m.csv")
    assert old.content_hash == old_hash != build_manifest(raw_root).content_hash
    write_manifest(old, tmp_path / "upgraded.csv")
    assert read_manifest(tmp_path / "upgraded.csv").content_hash == build_manifest(raw_root).content_hash
    (tmp_path / "m.csv").write_text(body.replace(",train,", ",val,", 1))
    with pytest.raises(ManifestError, match="content hash mismatch"):
        read_manifest(tmp_path / "m.csv")


def test_version_1_manifests_are_read_as_before(raw_root, tmp_path):
    """A file in the old layout: a `# qseg-manifest 1 {json}` line, the hash over the CSV alone."""
    new = build_manifest(raw_root)
    write_manifest(new, tmp_path / "new.csv")
    body = (tmp_path / "new.csv").read_text()
    old_hash = hashlib.sha256(body.encode()).hexdigest()
    meta = {k: v for k, v in new.meta.items() if k not in ("format", "version")}
    (tmp_path / "old.csv").write_text(MAGIC + canonical_json({**meta, "content_hash": old_hash}) + "\n" + body)
    old = read_manifest(tmp_path / "old.csv")
    assert old.content_hash == old_hash != new.content_hash  # shards labelled from it still match
    assert old.rows.equals(read_manifest(tmp_path / "new.csv").rows) and old.root == new.root
    assert manifest_or_root(tmp_path / "old.csv").content_hash == old_hash
    (tmp_path / "old.csv").write_text((tmp_path / "old.csv").read_text().replace(",train,", ",val,", 1))
    with pytest.raises(ManifestError, match="content hash mismatch"):
        read_manifest(tmp_path / "old.csv")
    write_manifest(old, tmp_path / "upgraded.csv")  # rewriting gives the new layout
    assert read_manifest(tmp_path / "upgraded.csv").content_hash == new.content_hash


@pytest.mark.parametrize("bad", ["../../etc/passwd", "/etc/passwd", "2011_09_26/../../outside.png"])
def test_path_escaping_the_root_is_refused(raw_root, tmp_path, bad):
    manifest = build_manifest(raw_root)
    rows = manifest.rows.copy()
    rows.loc[1, "right"] = bad
    write_manifest(Manifest(manifest.root, rows, "", manifest.meta), tmp_path / "evil.csv")
    with pytest.raises(ManifestError, match=r"row 1 .*column right: .*(escapes|relative)"):
        read_manifest(tmp_path / "evil.csv")


def _split_file(path, lines):
    path.write_text("\n".join(lines) + "\n")
    return path


def test_split_file_import(raw_root, tmp_path):
    train = _split_file(tmp_path / "train_files.txt", [
        "2011_09_26/2011_09_26_drive_0001_sync 0 l", "2011_09_26/2011_09_26_drive_0001_sync 1 r",
        "2011_09_26/2011_09_26_drive_0002_sync 1"])
    val = _split_file(tmp_path / "mine.txt", ["2011_09_26/2011_09_26_drive_0003_sync 0000000000 l"])
    result = run_cli("manifest", raw_root, "-o", tmp_path / "m.csv", "--split-file", train,
                     "--split-file", f"val={val}", "--json")
    assert result.exit_code == 0, result.output
    rows = read_manifest(tmp_path / "m.csv").rows
    assert rows["frame_id"].tolist() == [
        "2011_09_26_drive_0001_sync_0000000000", "2011_09_26_drive_0001_sync_0000000001_r",
        "2011_09_26_drive_0002_sync_0000000001", "2011_09_26_drive_0003_sync_0000000000"]
    assert rows["split"].tolist() == ["train", "train", "train", "val"]
    assert rows["side"].tolist() == ["l", "r", "l", "l"]
    manifest = read_manifest(tmp_path / "m.csv")
    mirrored, plain = manifest.load_frame(1), build_manifest(raw_root).load_frame(1)
    assert (mirrored.left == plain.right[:, ::-1]).all() and mirrored.gt_disparity is None


_LISTED = ("test_files.txt", ["2011_09_26/2011_09_26_drive_0001_sync 0 l",
                               "2011_09_26/2011_09_26_drive_0009_sync 4 l"])  # line 2: no such frame


def test_split_file_lines_without_a_frame_are_skipped_unless_strict(raw_root, tmp_path):
    listed = _split_file(tmp_path / _LISTED[0], _LISTED[1])
    result = run_cli("manifest", raw_root, "-o", tmp_path / "m.csv", "--split-file", listed)
    assert result.exit_code == 0 and "test_files.txt:2" in result.output and "1 skipped" in result.output
    strict = run_cli("manifest", raw_root, "-o", tmp_path / "s.csv", "--split-file", listed, "--strict")
    assert strict.exit_code != 0 and "test_files.txt:2" in strict.output and not (tmp_path / "s.csv").exists()


@pytest.mark.parametrize("files, message", [
    ([("val_files.txt", ["../../etc 3 l"])], "escapes"),
    ([("train.txt", ["2011_09_26/2011_09_26_drive_0001_sync l 0"])], "train.txt:1"),
    ([("x.txt", None)], "cannot tell the split"),
    ([_LISTED, ("val.txt", ["2011_09_26/2011_09_26_drive_0001_sync 0 l"])], "two splits")],
    ids=["escapes-root", "garbled-line", "unnamed-split", "frame-in-two-splits"])
def test_split_file_problems(raw_root, tmp_path, files, message):
    args = []
    for name, lines in files:
        args += ["--split-file", tmp_path / name if lines is None else _split_file(tmp_path / name, lines)]
    result = run_cli("manifest", raw_root, "-o", tmp_path / "m.csv", *args)
    assert result.exit_code != 0 and message in result.output


def test_bad_ratios_are_refused(raw_root, tmp_path):
    with pytest.raises(ManifestError, match="val_ratio"):
        ManifestConfig(val_ratio=1.5)
    result = run_cli("manifest", raw_root, "-o", tmp_path / "m.csv", "--val-ratio", 0.6, "--test-ratio", 0.5)
    assert result.exit_code != 0 and "must be < 1" in result.output


def test_manifest_or_root_refuses_what_is_neither(tmp_path):
    with pytest.raises(ManifestError, match="neither a manifest file nor a KITTI root"):
        manifest_or_root(tmp_path / "missing.csv")
    with pytest.raises(ManifestError, match="manifest not found"):
        read_manifest(tmp_path / "missing.csv")


@pytest.mark.parametrize("column, value, shown", [("height", "-3", "-3 is not an integer"),
                                                  ("fx", "inf", "inf is not a number"),
                                                  ("width", "abc", "'abc' is not an integer")])
def test_range_errors_show_the_value_as_written(raw_root, tmp_path, column, value, shown):
    # Issue 21 item 22: main printed numpy reprs ("np.int64(-3)", "np.float64(inf)").
    manifest = build_manifest(raw_root)
    rows = manifest.rows.astype(object)
    rows.loc[2, column] = value
    manifest.rows = rows
    write_manifest(manifest, tmp_path / "m.csv")  # sealed with the bad value: the hash matches
    with pytest.raises(ManifestError, match=f"row 2 .* column {column}: {shown} within") as err:
        read_manifest(tmp_path / "m.csv")
    assert "np." not in str(err.value)
