"""The fuzzer: the input surfaces (``surfaces``: each a target, bytes in and an ``Outcome`` out, and a seeded
generator of inputs) and the engine that drives them (``engine``: budgets, findings, shrinking, the corpus).
``python -m tools.fuzz`` runs it (``make fuzz``); ``tests/unit/test_fuzz_corpus.py`` replays the corpus."""
