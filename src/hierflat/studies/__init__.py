"""The paper's experiments as reproducible studies."""
