"""The forkserver's preload entry for our scorer: ``cache build --workers N`` with the forkserver start method
names this module in ``set_forkserver_preload`` (:data:`.runners.SCORER_PRELOAD`, :func:`.runners.run_pool`);
nothing else imports it. The standard library's forkserver can only import the modules it is given, so this
module's one statement is the server's explicit call of :func:`.preload.warm_up_once`: the server warms up once
and every worker is forked from it with the scorer's modules and compiled kernels in memory (the pool
initializer's own call of ``warm_up_once`` then has nothing to do).
"""

from .preload import warm_up_once

warm_up_once()
