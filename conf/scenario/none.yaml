# No scripted event: the evaluation's traffic as it is (the default; docs/scenarios.md).
name: none
