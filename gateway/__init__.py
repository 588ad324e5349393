"""The robot-side service: episodes through the loop on a backend, the rollout protocol and
its handling, landscapes and preflight checks."""
