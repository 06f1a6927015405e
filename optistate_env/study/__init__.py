"""The study: closed-loop trials, and the one-command reproduction of the paper's pipeline."""
