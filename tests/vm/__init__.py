"""A qemu VM with a real SocketCAN kernel, for the vcan tests (see docs/testing.md)."""
