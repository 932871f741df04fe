import shutil

from llit_bench.store import read_manifest, verify_manifest

from .conftest import run_cli


def _copy(smoke_datasets, tmp_path):
    root, manifest = smoke_datasets
    shutil.copytree(root, tmp_path / "root")
    shutil.copy(manifest, tmp_path / "smoke.json")
    return tmp_path / "root", tmp_path / "smoke.json"


def test_verify_passes_on_fresh_datasets(smoke_datasets):
    root, manifest = smoke_datasets
    res = run_cli(["datasets", "verify", str(manifest)], root)
    assert res.returncode == 0 and "2/2 datasets ok" in res.stdout


def test_verify_names_a_modified_and_a_truncated_file(smoke_datasets, tmp_path):
    root, manifest = _copy(smoke_datasets, tmp_path)
    first, second = (root / e["id"] / "data" / "main_data.hdf5" for e in read_manifest(manifest)["datasets"])
    data = bytearray(first.read_bytes())
    data[-100] ^= 0xFF  # flip a byte inside the array data
    first.write_bytes(bytes(data))
    second.write_bytes(second.read_bytes()[: second.stat().st_size // 2])
    problems = verify_manifest(manifest, root)
    assert len(problems) == 2
    assert problems[0].startswith(str(first)) and ("sha256 mismatch" in problems[0] or "unreadable" in problems[0])
    assert problems[1].startswith(str(second)) and "unreadable HDF5" in problems[1]
    res = run_cli(["datasets", "verify", str(manifest)], root)
    assert res.returncode == 1 and str(second) in res.stderr and "Traceback" not in res.stderr


def test_verify_reports_a_missing_dataset_with_the_command_to_make_it(smoke_datasets, tmp_path):
    root, manifest = _copy(smoke_datasets, tmp_path)
    entry = read_manifest(manifest)["datasets"][0]
    shutil.rmtree(root / entry["id"])
    (problem,) = verify_manifest(manifest, root)
    assert "missing" in problem and entry["command"] in problem


def test_list_shows_every_dataset(smoke_datasets):
    root, manifest = smoke_datasets
    res = run_cli(["datasets", "list", str(manifest)], root)
    assert res.returncode == 0 and res.stdout.count("llit/metaworld/") == 2
