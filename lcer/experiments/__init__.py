"""Many runs at once: a local pool of pinned single-core workers over ``lcer.train``."""
