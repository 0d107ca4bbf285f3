"""Scenario files: the YAML schema (:mod:`vampc.scenario.schema`) and loading them into built
parts (:mod:`vampc.scenario.load`)."""
