"""The central learner service (``gpp learner``): Zenoh in, ``gpp.learning`` inside."""
