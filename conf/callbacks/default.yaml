# Lightning callbacks, each a dict entry so experiments can add or drop them by key.
# The SSM callback (callbacks/ssm.yaml, settings in the ssm group) is on by default so that every
# correspondence run is also judged by the shape models it yields; switch it off with
# `callbacks.ssm=null` (on the 60-subject phantom, structure=all, it takes ~1-1.5 min on 2 cores:
# mostly specificity, then Dice; see conf/ssm/default.yaml to make it cheaper).
defaults:
  - ssm
