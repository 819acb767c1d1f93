#!/usr/bin/env bash
# The issue-10 flat run (exp=flat runs=1 controllers=[1], population 500, at the model's
# validated settings), one device call at a time: see train_exp.sh. Carry runs/flat_issue10.
NAME=flat_issue10 exec bash experiments/device/train_exp.sh exp=flat runs=1 controllers=[1]
