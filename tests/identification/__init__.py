"""Tests of torchfuzzy.identification, one file per stage or concern."""
