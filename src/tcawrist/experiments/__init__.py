"""The paper's experiments (Section V) on the digital twin, and the reproduction report."""
