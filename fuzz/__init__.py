"""The project's fuzz campaign: every input surface fed mutated real data, checked by oracles (docs/fuzzing.md).

    make fuzz                              # the whole campaign, FUZZ_SECONDS (default 600) split over the targets
    .venv/bin/python -m fuzz --list        # the targets
    .venv/bin/python -m fuzz --seconds 60 --targets cola-b-stream,config-yaml
    .venv/bin/python -m fuzz.replay TARGET FILE...   # one input again, uninstrumented, with its outcome

Layout: `registry` (the `@target` decorator), `targets/` (one module per input family), `seeds` (real captures
from ../shared/data and the emulators' output), `oracles` (what counts as a failure), `worker` (one target
under atheris, or the mutation engine where atheris does not install), `minimize`, `runner` (the campaign and
its report). A failing input is minimized and written to tests/fuzz_corpus/<target>/, which pytest replays.
"""
