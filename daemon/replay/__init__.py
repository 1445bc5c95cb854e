"""Replay of drive logs: hardware in the loop (`hil`: emulators and a CAN bus serve a log to an unchanged
daemon) and fast (`fast`: the daemon's runtime on recorded time, as fast as the CPU allows), and the comparison
of two runs' decisions and warnings (`compare`). docs/recording.md."""
