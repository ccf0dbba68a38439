"""Poll helpers, as node_wrangler's `nw_check_*`: an operator is available, or disabled saying why."""


def check(cls, problem):
    """True when there is no `problem`; else False, with `problem` as the operator's disabled reason."""
    if problem:
        cls.poll_message_set(problem)
        return False
    return True
