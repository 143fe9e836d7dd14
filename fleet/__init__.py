"""The fleet launcher (``gpp up``): a learner and N actors as supervised OS processes."""
