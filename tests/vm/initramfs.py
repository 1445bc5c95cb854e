"""Builds the VM's initramfs: a static busybox, the kernel modules for 9p and vcan, and an /init script.

Written in plain Python (a newc cpio writer and a modules.dep reader) so that building needs neither root,
nor `cpio`, nor `mkinitramfs`: the device node /dev/console is only a header in the archive.
"""

from __future__ import annotations

import gzip
import io
import lzma
import shutil
import stat
import subprocess
from collections.abc import Iterable
from pathlib import Path

# What the guest needs; their dependencies come from modules.dep, in load order.
# can_bcm: python-can's socketcan send_periodic uses the broadcast manager.
# can_isotp: the kernel ISO-TP socket, for tests that compare against it.
WANTED_MODULES = ("virtio_pci", "9pnet_virtio", "9p", "can_raw", "can_bcm", "can_isotp", "vcan")

BUSYBOX_CANDIDATES = ("/bin/busybox", "/usr/bin/busybox")


class InitramfsError(RuntimeError):
    """The initramfs cannot be built on this machine (missing module, busybox, or decompressor)."""


def module_name(path: str) -> str:
    """`kernel/net/can/can-raw.ko.xz` -> `can_raw` (the kernel treats '-' and '_' alike)."""
    base = path.rsplit("/", 1)[-1]
    return base.split(".ko", 1)[0].replace("-", "_")


def resolve_modules(modules_dir: Path, wanted: Iterable[str] = WANTED_MODULES) -> list[Path]:
    """The module files to insmod, dependencies first, skipping what is built into the kernel."""
    deps: dict[str, tuple[str, list[str]]] = {}
    for line in (modules_dir / "modules.dep").read_text().splitlines():
        if ":" not in line:
            continue
        path, _, rest = line.partition(":")
        deps[module_name(path)] = (path, [module_name(d) for d in rest.split()])
    builtin_file = modules_dir / "modules.builtin"
    builtin = {module_name(p) for p in builtin_file.read_text().split()} if builtin_file.exists() else set()

    order: list[str] = []

    def visit(name: str) -> None:
        if name in order or name in builtin:
            return
        if name not in deps:
            raise InitramfsError(f"kernel module {name!r} not found in {modules_dir}/modules.dep")
        for dep in deps[name][1]:
            visit(dep)
        order.append(name)

    for name in wanted:
        visit(name.replace("-", "_"))
    return [modules_dir / deps[name][0] for name in order]


def read_module(path: Path) -> bytes:
    """A module's ELF bytes; busybox insmod cannot read compressed modules, so decompress here."""
    data = path.read_bytes()
    if path.suffix == ".ko":
        return data
    if path.suffix == ".xz":
        return lzma.decompress(data)
    if path.suffix == ".gz":
        return gzip.decompress(data)
    if path.suffix == ".zst":
        try:
            from compression import zstd  # Python >= 3.14

            return zstd.decompress(data)
        except ImportError:
            pass
        if shutil.which("zstd"):
            return subprocess.run(["zstd", "-dc"], input=data, capture_output=True, check=True).stdout
        raise InitramfsError(f"{path} is zstd-compressed: install the `zstd` package to decompress it")
    raise InitramfsError(f"unknown module compression: {path}")


def find_busybox() -> Path:
    for candidate in BUSYBOX_CANDIDATES:
        path = Path(candidate)
        if path.exists() and b"/ld-linux" not in path.read_bytes()[:4096]:
            return path
    raise InitramfsError("no static busybox found: install the `busybox-static` package")


class CpioWriter:
    """The newc ("070701") format the kernel unpacks into its rootfs."""

    def __init__(self) -> None:
        self._out = io.BytesIO()
        self._ino = 1

    def _entry(self, name: str, mode: int, data: bytes = b"", rdev: tuple[int, int] = (0, 0)) -> None:
        encoded = name.encode() + b"\0"
        fields = (self._ino, mode, 0, 0, 1, 0, len(data), 0, 0, rdev[0], rdev[1], len(encoded), 0)
        self._out.write(b"070701" + b"".join(b"%08X" % f for f in fields) + encoded)
        self._pad()
        self._out.write(data)
        self._pad()
        self._ino += 1

    def _pad(self) -> None:
        self._out.write(b"\0" * (-self._out.tell() % 4))

    def directory(self, name: str) -> None:
        self._entry(name, stat.S_IFDIR | 0o755)

    def file(self, name: str, data: bytes, mode: int = 0o644) -> None:
        self._entry(name, stat.S_IFREG | mode, data)

    def char_device(self, name: str, major: int, minor: int) -> None:
        self._entry(name, stat.S_IFCHR | 0o600, rdev=(major, minor))

    def finish(self) -> bytes:
        self._entry("TRAILER!!!", 0)
        return self._out.getvalue()


def build_initramfs(modules_dir: Path, init_script: str, busybox: Path | None = None) -> bytes:
    """The gzipped cpio archive: /init, /bin/busybox, /lib/modules/*.ko and /modules.order."""
    cpio = CpioWriter()
    for directory in ("bin", "dev", "proc", "sys", "tmp", "host", "lib", "lib/modules"):
        cpio.directory(directory)
    cpio.char_device("dev/console", 5, 1)
    cpio.file("bin/busybox", (busybox or find_busybox()).read_bytes(), 0o755)
    names = []
    for path in resolve_modules(modules_dir):
        name = module_name(str(path)) + ".ko"
        cpio.file(f"lib/modules/{name}", read_module(path))
        names.append(name)
    cpio.file("modules.order", ("\n".join(names) + "\n").encode())
    cpio.file("init", init_script.encode(), 0o755)
    return gzip.compress(cpio.finish(), compresslevel=1)
