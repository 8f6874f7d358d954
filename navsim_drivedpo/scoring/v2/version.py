"""The v2 scorer's identity: its version (recorded in the header of every v2 cache it builds) and metric set."""

#: bump when any scored number can change
SCORER_VERSION = "drivedpo-epdms-2.2.0"
#: the metric set the v2 scorers produce (``scoring.metric_sets``): what a cache of them stores
METRIC_SET = "v2"
