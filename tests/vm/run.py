"""Run a command inside a throw-away qemu VM whose kernel has SocketCAN and a `vcan0` interface up.

The guest is a stock Debian kernel (the `linux-image-amd64` package, found in /boot) booted under software
emulation with this machine's root shared read-only over virtio-9p, so the command sees the same repository,
venv and paths as the host. It runs with a tmpfs /tmp and an environment that never writes to the shared root.

    .venv/bin/python -m tests.vm.run                       # the vcan tests (vcan_pytest_command)
    .venv/bin/python -m tests.vm.run -- pytest -m vcan -x -v
    .venv/bin/python -m tests.vm.run --debug -- ip -details link show vcan0
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

if __package__ in (None, ""):  # run as a script: python tests/vm/run.py
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from initramfs import InitramfsError, build_initramfs, find_busybox  # type: ignore[no-redef]
else:
    from .initramfs import InitramfsError, build_initramfs, find_busybox

REPO = Path(__file__).resolve().parents[2]
APT_PACKAGES = ("qemu-system-x86", "linux-image-amd64", "busybox-static")
QEMU = "qemu-system-x86_64"
MOUNT_TAG = "hostroot"
# The guest prints these on its console; the host reads them back.
READY_MARK = "ATLASCAR2-VM-READY"
EXIT_MARK = "ATLASCAR2-VM-EXIT="
EXIT_LINE = re.compile(re.escape(EXIT_MARK) + r"(\d+)$")  # searched: output without a final newline precedes it
ERROR_MARK = "ATLASCAR2-VM-ERROR:"
RETRY_NOTE = "tests.vm.run: the VM died before the command started; booting it once more"
# Set inside the guest, so a test can tell it runs in the VM (and not start another one).
IN_VM_ENV = "ATLASCAR2_IN_VM"


class VmError(RuntimeError):
    """The VM could not be built, booted, or did not report how the command ended."""


@dataclass(frozen=True)
class Kernel:
    version: str
    image: Path
    modules: Path


@dataclass(frozen=True)
class VmResult:
    exit_code: int
    output: str
    boot_s: float  # qemu start until the guest is about to run the command
    run_s: float  # the command itself
    total_s: float  # including building the initramfs and powering off


def _version_key(version: str) -> list[object]:
    return [(0, int(part)) if part.isdigit() else (1, part) for part in re.split(r"(\d+)", version)]


def find_kernel(boot: Path = Path("/boot"), modules_root: Path = Path("/lib/modules")) -> Kernel | None:
    """The newest readable /boot/vmlinuz-* whose modules (with modules.dep) are installed."""
    found = []
    for image in boot.glob("vmlinuz-*"):
        version = image.name.removeprefix("vmlinuz-")
        modules = modules_root / version
        if (modules / "modules.dep").exists() and os.access(image, os.R_OK):
            found.append(Kernel(version, image, modules))
    return max(found, key=lambda k: _version_key(k.version), default=None)


def missing_requirements() -> list[str]:
    """Why the VM cannot run here (empty when it can), each reason naming what to install."""
    missing = []
    if shutil.which(QEMU) is None:
        missing.append(f"{QEMU} not found (apt-get install qemu-system-x86)")
    if find_kernel() is None:
        unreadable = [p for p in Path("/boot").glob("vmlinuz-*") if not os.access(p, os.R_OK)]
        missing.append(f"kernel image not readable: {unreadable[0]} (chmod a+r it)" if unreadable else
                       "no kernel in /boot with modules in /lib/modules (apt-get install linux-image-amd64)")
    try:
        find_busybox()
    except InitramfsError as error:
        missing.append(str(error))
    return missing


def _paths_to_keep(cwd: Path) -> list[Path]:
    """Host paths the command needs; under /tmp they must stay visible through the guest's tmpfs /tmp."""
    repo = Path(__file__).resolve().parents[2]
    paths = {cwd, repo, Path(sys.prefix), Path(sys.base_prefix), Path(sys.executable).resolve().parent.parent}
    if (cwd.parent / "shared").is_dir():
        paths.add(cwd.parent / "shared")
    return sorted(p.resolve() for p in paths)


def guest_environment() -> dict[str, str]:
    """An environment for a read-only root: caches, bytecode and databases go to the guest's tmpfs."""
    path = ["/usr/local/sbin", "/usr/local/bin", "/usr/sbin", "/usr/bin", "/sbin", "/bin"]
    env = {
        "HOME": "/tmp",
        "TMPDIR": "/tmp",
        "LANG": "C.UTF-8",
        "TERM": "dumb",
        "PYTHONDONTWRITEBYTECODE": "1",
        "PYTHONUNBUFFERED": "1",
        "PYTEST_ADDOPTS": "-p no:cacheprovider",
        "HYPOTHESIS_STORAGE_DIRECTORY": "/tmp/hypothesis",
        "ATLASCAR2_CACHE_DIR": "/tmp/cache",
        "NUMBA_CACHE_DIR": "/tmp/numba",
        IN_VM_ENV: "1",
    }
    if sys.prefix != sys.base_prefix:  # a venv: its bin first, as if activated
        env["VIRTUAL_ENV"] = sys.prefix
        path.insert(0, str(Path(sys.prefix) / "bin"))
    env["PATH"] = ":".join(path)
    return env


def init_script(command: list[str], cwd: Path, debug: bool = False) -> str:
    """The guest's /init (busybox sh): modules, mounts, vcan0, then the command chrooted into the host root."""
    q = shlex.quote
    keep = "\n".join(  # the host's /tmp is reachable at /hosttmp, under the guest's tmpfs
        f"mkdir -p /host{q(str(p))} && mount --bind {q(str('/hosttmp' / p.relative_to('/tmp')))} /host{q(str(p))}"
        for p in _paths_to_keep(cwd) if p.is_relative_to("/tmp"))
    env = " ".join(q(f"{k}={v}") for k, v in guest_environment().items())
    run = f"cd {q(str(cwd))} && exec \"$@\""
    return f"""#!/bin/busybox sh
/bin/busybox --install -s /bin
export PATH=/bin
{"set -x" if debug else ""}
fail() {{ echo "{ERROR_MARK} $*"; poweroff -f; sleep 10; }}
mount -t devtmpfs dev /dev
exec </dev/console >/dev/console 2>&1
mount -t proc proc /proc
mount -t sysfs sys /sys
for module in $(cat /modules.order); do
    insmod /lib/modules/$module || fail "insmod $module"
done
mount -t 9p -o ro,trans=virtio,version=9p2000.L,msize=512000,cache=loose {MOUNT_TAG} /host \\
    || fail "mounting the host root over 9p"
mkdir -p /hosttmp && mount --bind /host/tmp /hosttmp
mount -t proc proc /host/proc && mount -t sysfs sys /host/sys && mount -t devtmpfs dev /host/dev \\
    && mkdir -p /host/dev/shm /host/dev/pts && mount -t tmpfs shm /host/dev/shm \\
    && mount -t devpts devpts /host/dev/pts && mount -t tmpfs tmp /host/tmp && mount -t tmpfs run /host/run \\
    || fail "mounting /proc /sys /dev /tmp /run in the host root"
{keep}
ip link set lo up || fail "bringing up lo"
ip link add dev vcan0 type vcan && ip link set up vcan0 || fail "creating vcan0"
echo {READY_MARK}
chroot /host /usr/bin/env -i {env} /bin/sh -c {q(run)} sh {" ".join(q(c) for c in command)}
code=$?
echo  # in case the command's output did not end with a newline
echo "{EXIT_MARK}$code"
poweroff -f
"""


def qemu_command(kernel: Kernel, initrd: Path, debug: bool = False) -> list[str]:
    # no_timer_check: under TCG on a loaded host the IO-APIC timer check can fail and panic the boot.
    append = ("console=ttyS0 panic=-1 no_timer_check random.trust_cpu=on mitigations=off"
              + ("" if debug else " quiet loglevel=3"))
    return [
        QEMU, "-accel", os.environ.get("ATLASCAR2_VM_ACCEL", "tcg"),
        "-cpu", "max",  # numpy's baseline needs SSE4.2/POPCNT, which the default qemu64 CPU lacks
        "-m", "1024", "-smp", "1", "-nographic", "-no-reboot", "-nic", "none",
        "-kernel", str(kernel.image), "-initrd", str(initrd), "-append", append,
        "-virtfs", f"local,path=/,mount_tag={MOUNT_TAG},security_model=none,readonly=on,multidevs=remap",
    ]


@dataclass
class _Console:
    """What one boot printed, and when the guest reached the markers (monotonic s)."""

    lines: list[str]
    ready_at: float | None = None
    exit_at: float | None = None
    qemu_exit: int | None = None


def _boot(argv: list[str], deadline: float, echo: TextIO | None) -> _Console:
    console = _Console([])
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)

    def pump() -> None:
        assert proc.stdout is not None
        for raw in proc.stdout:
            line = raw.decode(errors="replace").rstrip("\r\n")
            console.lines.append(line)
            if line.endswith(READY_MARK) and console.ready_at is None:  # BIOS escapes may precede it
                console.ready_at = time.monotonic()
            elif EXIT_LINE.search(line):
                console.exit_at = time.monotonic()
            if echo is not None:
                echo.write(line + "\n")
                echo.flush()

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    try:
        console.qemu_exit = proc.wait(timeout=max(0.0, deadline - time.monotonic()))
    except subprocess.TimeoutExpired:
        pass
    finally:  # also on Ctrl-C: never leave a qemu behind
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        reader.join(5)
    return console


def vcan_test_files(tests: Path = REPO / "tests") -> list[Path]:
    """Test modules that mark tests vcan; only these are collected in the VM, where every import is slow."""
    return sorted(p for p in tests.rglob("test_*.py") if "mark.vcan" in p.read_text(encoding="utf-8"))


def vcan_pytest_command() -> list[str]:
    """pytest on the vcan tests, without the hypothesis plugin (~8 s to load under TCG; @given works without)."""
    files = [str(p.relative_to(REPO)) for p in vcan_test_files()]
    return [sys.executable, "-m", "pytest", "-p", "no:hypothesispytest", "-m", "vcan", "-q", "-rfEs", *files]


def run_in_vm(command: list[str] | None = None, cwd: Path = REPO, timeout_s: float = 600.0,
              echo: TextIO | None = None, debug: bool = False, kernel: Kernel | None = None) -> VmResult:
    """Boot the VM, run `command` (default: the vcan tests) in `cwd`, and return how it ended.

    The guest's console is copied line by line to `echo` as it arrives. `kernel` defaults to the newest
    installed one. A boot that dies before the command starts (a kernel panic) is retried once. Raises
    VmError when the VM cannot start, fails to set up, or does not report an exit code within `timeout_s`.
    """
    if missing := missing_requirements():
        raise VmError("; ".join(missing))
    kernel = kernel or find_kernel()
    assert kernel is not None
    command = command or vcan_pytest_command()
    start = time.monotonic()
    deadline = start + timeout_s
    with tempfile.TemporaryDirectory(prefix="atlascar2-vm-") as scratch:
        initrd = Path(scratch) / "initrd.gz"
        try:
            initrd.write_bytes(build_initramfs(kernel.modules, init_script(command, cwd.resolve(), debug)))
        except InitramfsError as error:
            raise VmError(str(error)) from error
        for attempt in range(2):
            if attempt and echo is not None:
                echo.write(f"{RETRY_NOTE}\n")
            console = _boot(qemu_command(kernel, initrd, debug), deadline, echo)
            died_booting = console.qemu_exit is not None and console.ready_at is None
            if not died_booting or any(ERROR_MARK in line for line in console.lines):
                break
    total = time.monotonic() - start
    tail = "; its last output:\n" + "\n".join(console.lines[-40:])
    if console.qemu_exit is None:
        raise VmError(f"the VM did not finish within {timeout_s:.0f} s" + tail)
    codes = [int(m.group(1)) for line in console.lines if (m := EXIT_LINE.search(line))]
    if not codes:
        errors = [line.split(ERROR_MARK, 1)[1].strip() for line in console.lines if ERROR_MARK in line]
        raise VmError((f"the VM failed to set up: {errors[-1]}" if errors else
                       f"the VM ended (qemu exit {console.qemu_exit}) without reporting an exit code") + tail)
    booted = console.ready_at or start
    return VmResult(codes[-1], "\n".join(console.lines), booted - start, (console.exit_at or booted) - booted,
                    total)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tests.vm.run",
        description="Run a command (default: the vcan tests) in a qemu VM with SocketCAN and vcan0 up.")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds for the whole VM (default 600)")
    parser.add_argument("--cwd", type=Path, default=REPO, help="directory to run the command in (the repo)")
    parser.add_argument("--debug", action="store_true", help="kernel messages and a traced /init")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="after `--`: the command and its arguments")
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    try:
        result = run_in_vm(command or None, args.cwd, args.timeout, echo=sys.stdout, debug=args.debug)
    except VmError as error:
        print(f"tests.vm.run: {error}", file=sys.stderr)
        return 125
    print(f"tests.vm.run: exit {result.exit_code}; boot {result.boot_s:.1f} s, command {result.run_s:.1f} s, "
          f"total {result.total_s:.1f} s", file=sys.stderr)
    return result.exit_code


if __name__ == "__main__":
    sys.exit(main())
