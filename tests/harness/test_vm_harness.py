"""The qemu VM harness (tests/vm): its initramfs builder on the host, and what the booted guest provides."""

from __future__ import annotations

import gzip
import io
import json
import lzma
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from vm import run as vm_run
from vm.initramfs import CpioWriter, InitramfsError, build_initramfs, module_name, read_module, resolve_modules
from vm.run import IN_VM_ENV, REPO, Kernel, VmError, find_kernel, init_script, missing_requirements, run_in_vm

needs_busybox = pytest.mark.skipif(shutil.which("busybox") is None, reason="busybox not installed "
                                   "(apt-get install busybox-static)")


def _unpack(archive: bytes, into: Path, *names: str) -> None:
    """Unpack with busybox cpio: an implementation independent of ours."""
    subprocess.run(["busybox", "cpio", "-i", "-d", *names], input=archive, cwd=into, check=True,
                   capture_output=True)


def _fake_modules(root: Path, dep_lines: list[str], builtin: list[str] = ()) -> Path:
    root.mkdir(parents=True)
    (root / "modules.dep").write_text("\n".join(dep_lines) + "\n")
    (root / "modules.builtin").write_text("".join(f"{b}\n" for b in builtin))
    for line in dep_lines:
        path = root / line.split(":")[0]
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"\x7fELF " + path.name.encode())
    return root


def test_module_names_treat_dash_and_underscore_alike() -> None:
    assert module_name("kernel/net/can/can-raw.ko") == "can_raw"
    assert module_name("kernel/net/9p/9pnet_virtio.ko.zst") == "9pnet_virtio"


def test_modules_resolve_dependencies_first_and_skip_builtins(tmp_path: Path) -> None:
    modules = _fake_modules(tmp_path / "m", [
        "kernel/vcan.ko: kernel/can-dev.ko",
        "kernel/can-dev.ko:",
        "kernel/can-raw.ko: kernel/can.ko",
        "kernel/can.ko:",
        "kernel/9p.ko: kernel/9pnet.ko kernel/netfs.ko",
        "kernel/9pnet.ko:",
    ], builtin=["kernel/netfs.ko"])
    order = [module_name(str(p)) for p in resolve_modules(modules, ["can-raw", "vcan", "9p", "can"])]
    assert order == ["can", "can_raw", "can_dev", "vcan", "9pnet", "9p"]


def test_a_missing_module_is_a_clear_error(tmp_path: Path) -> None:
    modules = _fake_modules(tmp_path / "m", ["kernel/can.ko:"])
    with pytest.raises(InitramfsError, match="'vcan' not found"):
        resolve_modules(modules, ["vcan"])


@pytest.mark.parametrize("suffix, compress", [(".ko", bytes), (".ko.xz", lzma.compress),
                                              (".ko.gz", gzip.compress)])
def test_compressed_modules_are_unpacked_for_busybox_insmod(
        tmp_path: Path, suffix: str, compress: Callable[[bytes], bytes]) -> None:
    elf = b"\x7fELF" + os.urandom(4096)
    path = tmp_path / f"vcan{suffix}"
    path.write_bytes(compress(elf))
    assert read_module(path) == elf


@pytest.mark.skipif(shutil.which("zstd") is None, reason="zstd not installed")
def test_zstd_modules_are_unpacked(tmp_path: Path) -> None:
    elf = b"\x7fELF" + os.urandom(4096)
    path = tmp_path / "vcan.ko.zst"
    path.write_bytes(subprocess.run(["zstd", "-c"], input=elf, capture_output=True, check=True).stdout)
    assert read_module(path) == elf


@needs_busybox
def test_the_cpio_archive_unpacks_with_busybox(tmp_path: Path) -> None:
    cpio = CpioWriter()
    cpio.directory("bin")
    cpio.file("bin/tool", b"#!/bin/sh\necho odd-length\n", 0o755)
    cpio.file("empty", b"")
    cpio.char_device("console", 5, 1)
    archive = cpio.finish()
    listing = subprocess.run(["busybox", "cpio", "-t", "-v"], input=archive, capture_output=True, check=True)
    console = next(line for line in listing.stdout.decode().splitlines() if line.endswith(" console"))
    assert console.startswith("crw-------")
    header = archive[archive.index(b"console\0") - 110:]  # newc: rdevmajor, rdevminor are fields 10 and 11
    assert (int(header[78:86], 16), int(header[86:94], 16)) == (5, 1)

    _unpack(archive, tmp_path, "bin/tool", "empty")  # a device node would need root to create
    assert (tmp_path / "bin/tool").read_bytes() == b"#!/bin/sh\necho odd-length\n"
    assert os.access(tmp_path / "bin/tool", os.X_OK)
    assert (tmp_path / "empty").read_bytes() == b""


@needs_busybox
def test_the_initramfs_holds_init_busybox_and_modules_in_load_order(tmp_path: Path) -> None:
    modules = _fake_modules(tmp_path / "m", [
        "kernel/virtio_pci.ko: kernel/virtio.ko", "kernel/virtio.ko:", "kernel/9pnet_virtio.ko: kernel/virtio.ko",
        "kernel/9p.ko:", "kernel/can-raw.ko: kernel/can.ko", "kernel/can.ko:", "kernel/can-bcm.ko: kernel/can.ko",
        "kernel/can-isotp.ko: kernel/can.ko", "kernel/vcan.ko:"])
    (modules / "kernel/vcan.ko").unlink()
    (modules / "kernel/vcan.ko.xz").write_bytes(lzma.compress(b"\x7fELF vcan"))
    (modules / "modules.dep").write_text((modules / "modules.dep").read_text().replace("vcan.ko:", "vcan.ko.xz:"))
    busybox = tmp_path / "busybox"
    busybox.write_bytes(b"\x7fELF static busybox")
    (tmp_path / "out").mkdir()
    _unpack(gzip.decompress(build_initramfs(modules, "#!/bin/busybox sh\necho hi\n", busybox)), tmp_path / "out")
    out = tmp_path / "out"
    assert (out / "init").read_text() == "#!/bin/busybox sh\necho hi\n" and os.access(out / "init", os.X_OK)
    assert (out / "bin/busybox").read_bytes() == b"\x7fELF static busybox"
    order = (out / "modules.order").read_text().split()
    assert order == ["virtio.ko", "virtio_pci.ko", "9pnet_virtio.ko", "9p.ko", "can.ko", "can_raw.ko",
                     "can_bcm.ko", "can_isotp.ko", "vcan.ko"]
    assert (out / "lib/modules/vcan.ko").read_bytes() == b"\x7fELF vcan"


def test_the_newest_kernel_with_modules_is_chosen(tmp_path: Path) -> None:
    boot, lib = tmp_path / "boot", tmp_path / "lib"
    boot.mkdir()
    for version in ("6.1.0-9-amd64", "6.10.0-1-amd64", "6.2.0-1-amd64", "6.99.0-1-amd64"):
        (boot / f"vmlinuz-{version}").write_bytes(b"kernel")
    for version in ("6.1.0-9-amd64", "6.10.0-1-amd64", "6.2.0-1-amd64"):  # 6.99 has no modules installed
        (lib / version).mkdir(parents=True)
        (lib / version / "modules.dep").write_text("")
    kernel = find_kernel(boot, lib)
    assert kernel is not None and kernel.version == "6.10.0-1-amd64"
    assert kernel.image == boot / "vmlinuz-6.10.0-1-amd64" and kernel.modules == lib / "6.10.0-1-amd64"
    assert find_kernel(tmp_path / "nothing", lib) is None


def test_the_guest_command_keeps_its_arguments_directory_and_environment(tmp_path: Path) -> None:
    """Runs the /init's chroot line on the host (without the chroot) to check its shell quoting."""
    argv = ["a b", "it's", "$HOME", "--flag=\"x\""]
    probe = "import json, os, sys; print(json.dumps([sys.argv[1:], os.getcwd(), os.environ['HOME'], " \
            f"os.environ['{IN_VM_ENV}'], os.environ['PYTHONDONTWRITEBYTECODE']]))"
    script = init_script([sys.executable, "-c", probe, *argv], tmp_path)
    line = next(line for line in script.splitlines() if line.startswith("chroot /host "))
    result = subprocess.run(["sh", "-c", line.removeprefix("chroot /host ")], capture_output=True, text=True,
                            check=True)
    assert json.loads(result.stdout) == [argv, str(tmp_path.resolve()), "/tmp", "1", "1"]


def test_a_working_directory_under_tmp_stays_visible_through_the_guest_tmpfs() -> None:
    script = init_script(["true"], Path("/tmp/clone/atlascar2-nav"))
    assert "mount --bind /hosttmp/clone/atlascar2-nav /host/tmp/clone/atlascar2-nav" in script
    assert "mount -t tmpfs tmp /host/tmp" in script.split("mount --bind /hosttmp/clone")[0]


def test_the_ready_and_exit_markers_come_after_vcan0_and_the_command() -> None:
    script = init_script(["true"], REPO)
    assert script.index("type vcan") < script.index("ATLASCAR2-VM-READY") < script.index("chroot /host")
    assert script.index("chroot /host") < script.index("ATLASCAR2-VM-EXIT=$code") < script.index("poweroff -f\n")


def _facts(tmp_path: Path) -> str:
    return ("ip -o link show vcan0 | grep -q 'UP' && echo vcan0-up; "
            f"touch {REPO}/.vm-write-probe 2>/dev/null || echo root-read-only; "
            "touch /tmp/probe && echo tmp-writable; "
            f"echo in-vm=${IN_VM_ENV}; echo cwd=$(pwd); cat here.txt; exit 3")


@pytest.mark.vm
@pytest.mark.timeout(600)
@pytest.mark.skipif(bool(os.environ.get(IN_VM_ENV)), reason="already inside the VM")
def test_the_guest_has_vcan0_a_read_only_root_and_reports_the_exit_code(tmp_path: Path) -> None:
    if missing := missing_requirements():
        pytest.skip("; ".join(missing))
    (tmp_path / "here.txt").write_text("host-file-seen\n")
    result = run_in_vm(["sh", "-c", _facts(tmp_path)], cwd=tmp_path, timeout_s=300)
    assert result.exit_code == 3
    for fact in ("vcan0-up", "root-read-only", "tmp-writable", "in-vm=1", f"cwd={tmp_path.resolve()}",
                 "host-file-seen"):
        assert fact in result.output.splitlines(), fact
    assert 0 < result.boot_s < result.total_s and result.run_s > 0


@pytest.mark.vm
@pytest.mark.skipif(bool(os.environ.get(IN_VM_ENV)), reason="already inside the VM")
def test_a_vm_that_does_not_finish_in_time_is_killed_and_reported() -> None:
    if missing := missing_requirements():
        pytest.skip("; ".join(missing))
    with pytest.raises(VmError, match="did not finish within 1 s"):
        run_in_vm(["sleep", "600"], timeout_s=1)


@pytest.mark.vm
@pytest.mark.timeout(600)
@pytest.mark.skipif(bool(os.environ.get(IN_VM_ENV)), reason="already inside the VM")
def test_a_module_that_will_not_load_names_the_failed_step(tmp_path: Path) -> None:
    if missing := missing_requirements():
        pytest.skip("; ".join(missing))
    real = find_kernel()
    assert real is not None
    modules = tmp_path / "modules"
    dep = (real.modules / "modules.dep").read_text()
    for path in resolve_modules(real.modules):
        relative = str(path.relative_to(real.modules))
        if module_name(relative) == "vcan":  # a plain .ko whatever the kernel compresses with
            dep = dep.replace(f"{relative}:", "kernel/vcan.ko:")
            relative, data = "kernel/vcan.ko", b"not an ELF module"
        else:
            data = path.read_bytes()
        (modules / relative).parent.mkdir(parents=True, exist_ok=True)
        (modules / relative).write_bytes(data)
    (modules / "modules.dep").write_text(dep)
    with pytest.raises(VmError, match=re.escape("failed to set up: insmod vcan.ko")):
        run_in_vm(["true"], timeout_s=300, kernel=Kernel(real.version, real.image, modules))


@pytest.mark.vm
@pytest.mark.timeout(600)
@pytest.mark.skipif(bool(os.environ.get(IN_VM_ENV)), reason="already inside the VM")
def test_a_boot_that_dies_before_the_command_is_retried_once(monkeypatch: pytest.MonkeyPatch) -> None:
    if missing := missing_requirements():
        pytest.skip("; ".join(missing))
    # An /init that exits panics the kernel ("Attempted to kill init"), as a flaky early boot would.
    monkeypatch.setattr(vm_run, "init_script", lambda *args, **kwargs: "#!/bin/busybox sh\nexit 1\n")
    echo = io.StringIO()
    with pytest.raises(VmError, match="without reporting an exit code"):
        run_in_vm(["true"], timeout_s=300, echo=echo)
    assert echo.getvalue().count(vm_run.RETRY_NOTE) == 1
    assert echo.getvalue().count("Attempted to kill init") == 2
