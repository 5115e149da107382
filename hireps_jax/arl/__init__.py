"""Active reward learning from ratings (chapter 4): the GP reward model (§4.2.1), the
acquisition functions and the sample-based query loop (§4.3.1, §4.5.4), Expected
Policy Divergence (§4.4), the engine setting "arl" (`arl.runner`, Table 4.1) and the
persisted ratings of a human rater (`arl.ratings`)."""

from hireps_jax.arl import acquisition, epd, gp
from hireps_jax.arl.gp import GPData, GPParams, GPPosterior

__all__ = ["GPData", "GPParams", "GPPosterior", "acquisition", "epd", "gp"]
