"""The plugin's one exception type."""


class ZooConfigError(ValueError):
    """A zoo run of pcpo/grpcpo is misconfigured (missing source, unknown hyperparameter, ...).

    Raised before any model is built. Its message names the problem and the fix; when it reaches
    the top of ``python -m rl_zoo3.train`` the plugin prints it without a traceback (set
    ``SB3_GRCPO_TRACEBACK=1`` to see one).
    """
