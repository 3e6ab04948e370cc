# tritex demo configuration: runs on the small dataset in resources/demo on 2 CPU cores.
# Validated against workflow/schemas/config.schema.yaml when the workflow starts.
preset: cpu      # named parameter sets: cpu (2-core default) and paper (GPU, the paper's sizes)

categories:
  fish:
    sources: {blub: resources/demo/fish/blub.glb}
    targets: {clownfish: resources/demo/fish/clownfish.glb, shark: resources/demo/fish/shark.glb}
  quadrupeds:
    sources: {spot: resources/demo/quadrupeds/spot.glb}
    targets: {cow: resources/demo/quadrupeds/cow.glb, pig: resources/demo/quadrupeds/pig.glb, horse: resources/demo/quadrupeds/horse.glb}

assets:          # optional per-asset overrides (degrees, applied before normalization)
  spot: {rotate_y: 180}

transfer:        # fmap (the preset's default) writes results/transfer; the network is trained and shown beside it
  compare: [network]

scenes:          # node-name glob -> category/source; every matched mesh is textured by that model
  farm:
    file: resources/demo/scenes/farm.glb
    assign: {"cow_*": quadrupeds/spot, "pig_*": quadrupeds/spot, "horse_*": quadrupeds/spot, "fish_*": fish/blub, "shark_*": fish/blub}

# Any section of the preset can be overridden key by key, e.g.:
# simplify: {faces: 10000}
# augment: {count: 5}
