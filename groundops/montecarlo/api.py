"""Descent Monte Carlo campaigns (``groundops montecarlo``): public names.

>>> from groundops.montecarlo.api import Campaign, run_campaign   # doctest: +SKIP
>>> run_campaign(Campaign(), runs=20, seed=1, out=Path("mc"))      # doctest: +SKIP
"""

from ._campaign import Campaign as Campaign
from ._campaign import Criteria as Criteria
from ._campaign import Dispersions as Dispersions
from ._campaign import run_one as run_one
from ._execute import fly_only as fly_only
from ._execute import k_table as k_table
from ._execute import report_campaign as report_campaign
from ._execute import rerun as rerun
from ._execute import run_campaign as run_campaign
from ._execute import summarise as summarise
from ._execute import verify_runs as verify_runs
from ._stats import LEVELS as LEVELS
from ._stats import Ellipse as Ellipse
from ._stats import binomial_check as binomial_check
from ._stats import ellipses as ellipses
from ._stats import mahalanobis_k as mahalanobis_k
from .errors import CampaignError as CampaignError

__all__ = ["LEVELS", "Campaign", "CampaignError", "Criteria", "Dispersions", "Ellipse",
           "binomial_check", "ellipses", "fly_only", "k_table", "mahalanobis_k", "report_campaign",
           "rerun", "run_campaign", "run_one", "summarise", "verify_runs"]
