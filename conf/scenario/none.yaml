# No scripted event: the evaluation's traffic as it is (the default; README, Scenarios).
name: none
