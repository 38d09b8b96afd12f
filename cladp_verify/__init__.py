"""cladp-verify: verification of concurrent-learning approximate optimal regulation
controllers (Kamalapurkar, Walters, Dixon) on plants delivered as FMUs."""

__version__ = "0.1.0"
