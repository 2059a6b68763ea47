"""Tests of torchfuzzy.clustering, one file per module."""
