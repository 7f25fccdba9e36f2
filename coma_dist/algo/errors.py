"""What a learner raises when training cannot go on (both learner kinds, and the run driver that stops on it)."""


class NonFiniteError(RuntimeError):
    """Too many consecutive updates had a non-finite loss, gradient or target."""


def count_nonfinite(counters: dict[str, int], limit: int) -> None:
    """Count one skipped non-finite update; raise once ``limit`` have come in a row (``learner.max_nonfinite_updates``).

    ``counters`` holds ``nonfinite_skips`` (all of them) and ``consecutive_nonfinite`` (reset by a good update).
    """
    counters["nonfinite_skips"] += 1
    counters["consecutive_nonfinite"] += 1
    if counters["consecutive_nonfinite"] >= limit:
        raise NonFiniteError(
            f"{counters['consecutive_nonfinite']} consecutive non-finite updates "
            f"(learner.max_nonfinite_updates={limit}); check rewards, inputs and learning rates"
        )
