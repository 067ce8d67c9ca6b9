"""The offline study: the compiled lockstep runs of the paper's experiments, their tables and
figures, and the fits and conformance checks against PX4's own flights."""
