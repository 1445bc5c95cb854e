"""The mutation engine used where atheris does not install: byte-level mutations and splices, with the
target's dictionary of tokens (markers, command names, YAML syntax). No coverage feedback: the worker keeps
inputs that reach an outcome it has not seen."""

from __future__ import annotations

import random

INTERESTING = (b"\x00", b"\xff", b"\x7f", b"\x80", b"\x00\x00", b"\xff\xff", b"\x7f\xff\xff\xff", b"\x80\x00\x00\x00",
               b"\xff\xff\xff\xff", b"\x00\x00\x00\x00", b"\x00\x00\xea\x60")


class Mutator:
    def __init__(self, dictionary: tuple[bytes, ...], max_len: int, rng: random.Random) -> None:
        self.tokens = dictionary + INTERESTING
        self.max_len = max_len
        self.rng = rng

    def mutate(self, data: bytes, other: bytes) -> bytes:
        out = bytearray(data)
        for _ in range(self.rng.choice((1, 1, 2, 3, 4, 8))):
            self._one(out, other)
        return bytes(out[:self.max_len])

    def _one(self, out: bytearray, other: bytes) -> None:
        rng = self.rng
        at = rng.randrange(len(out) + 1)
        op = rng.randrange(9)
        if op == 0 and out:  # flip a bit
            i = rng.randrange(len(out))
            out[i] ^= 1 << rng.randrange(8)
        elif op == 1 and out:  # set a byte
            out[rng.randrange(len(out))] = rng.randrange(256)
        elif op == 2:  # insert a token
            out[at:at] = rng.choice(self.tokens)
        elif op == 3 and out:  # overwrite with a token
            token = rng.choice(self.tokens)
            out[at:at + len(token)] = token
        elif op == 4 and out:  # delete a run
            del out[at:at + rng.choice((1, 2, 4, 8, 64, 512))]
        elif op == 5 and out:  # duplicate a run
            end = min(len(out), at + rng.choice((1, 4, 16, 256, 4096)))
            out[at:at] = out[at:end] * rng.choice((1, 2, 8))
        elif op == 6 and other:  # splice in a piece of another input
            start = rng.randrange(len(other))
            out[at:at] = other[start:start + rng.choice((4, 32, 512, 8192))]
        elif op == 7 and out:  # cut
            del out[rng.randrange(len(out)):]
        else:  # repeat one byte many times (garbage runs)
            out[at:at] = bytes([rng.randrange(256) if rng.random() < 0.5 else 2]) * rng.choice((16, 256, 4096))
