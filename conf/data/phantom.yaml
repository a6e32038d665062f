# The embedded synthetic knee phantom (generated on first use, then reused).
kind: phantom
n_subjects: 60
seed: 0
spacing: [0.6, 0.6, 0.7]
test_fraction: 0.3
pathology_fraction: 0.25
root: ${paths.data_dir}/phantom_n${data.n_subjects}_seed${data.seed}
labels: {FB: 1, FC: 2, TB: 3, TCM: 4, TCL: 5}
split_tibial_cartilage: null
knee_side: right
max_subjects: null
