"""`vocab.COUNTRIES` as parallel arrays: each country's name, share of titles, language and country code."""

from __future__ import annotations

import numpy as np

from rlqopt.workloads.imdb import vocab

COUNTRY_NAMES = list(vocab.COUNTRIES)
COUNTRY_SHARE = np.array([v[2] for v in vocab.COUNTRIES.values()])
LANGUAGES = list(dict.fromkeys(v[0] for v in vocab.COUNTRIES.values()))
COUNTRY_LANGUAGE = np.array([LANGUAGES.index(v[0]) for v in vocab.COUNTRIES.values()])
COUNTRY_CODES = list(dict.fromkeys(v[1] for v in vocab.COUNTRIES.values()))
COUNTRY_CODE = np.array([COUNTRY_CODES.index(v[1]) for v in vocab.COUNTRIES.values()])
