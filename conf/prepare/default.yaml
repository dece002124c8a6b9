# tcp prepare's options (tcp.core.schema.PrepareConfig), selected by `tcp prepare` itself (+prepare=default); an
# experiment (`tcp train`) has prepare: null. One job fills the feature cache for its share of the run logs:
#   shard: 0      0 <= shard < shards: the runs shard, shard + shards, ... of the run logs sorted by path
#   shards: 1     how many shares (jobs), e.g. 4 jobs on joblib (or tcp prepare --jobs 4):
#                 tcp prepare -m prepare.shards=4 'prepare.shard=range(4)' hydra/launcher=joblib
defaults:
  - /schema/prepare@_here_
  - _self_
