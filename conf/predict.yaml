# A trained run's shape model applied to new segmentations (kneefm/runs/predict.py):
# python predict.py run=logs/runs/icp_all/<time> input=<label map or folder> task=regularise|complete
# Per subject: <output dir>/<id>/ (regularise: regularised.nii.gz, model_fit.nii.gz, fit_<S>.ply;
# complete: predicted_<S>.ply, predicted_<S>_std.npy, completed.nii.gz; both: report.json).
defaults:
  - paths: default
  - hydra: default
  - _self_

# the run directory (train.py; holds run.yaml and ssm_models/<predict.model>.npz)
run: ???
# one label map (.nii.gz, .nii, .mhd, .mha, .nrrd, .nhdr) or a folder of them
input: ???
# regularise (the paper's Sec. 4.2: M_R and M_SSM) | complete (Sec. 4.3: missing structures predicted)
task: regularise
task_name: predict
predict:
  # a model saved by the run: ssm_models/<model>.npz (e.g. pca_pdm; per-structure schemes are not
  # joint models and cannot predict one structure from another)
  model: pca_pdm
  # regularisation weight / posterior noise variance (mm^2); null: the run's ssm.applications.reg_weight
  # (its .hydra/config.yaml), else 1e3
  reg_weight: null
  # task=complete: the structures to predict (null: every model structure absent from the input);
  # a missing structure not named here is an error
  structures: null
  # label values {FB: 1, ...} (null: the run's data.labels)
  labels: null
  # one tibial-cartilage label to split into TCM / TCL (e.g. 4 for OAI-ZIB; null: the run's
  # data.split_tibial_cartilage); written back as that one label in every output label map
  split_tibial_cartilage: null
  # the inputs' knee side (right | left; null: the run's data.knee_side), unless knee_sides (a CSV
  # of id,side rows, id = file name without suffix) names it; an input of the other side than the
  # model's knees is mirrored onto them (reflection of world x), its outputs reflected back
  knee_side: null
  knee_sides: null
  # iterations of the pose + shape fit
  max_iter: 50
  # a subject far outside the model is warned about (report.json "warnings"): fit RMS on the
  # observed structures above this (mm) ...
  rms_bound_mm: 3.0
  # ... or a shape coefficient beyond this many standard deviations |b_j| / sqrt(lambda_j)
  sd_bound: 3.0

hydra:
  run:
    dir: ${paths.log_dir}/predict/${kneefm_run_id:}
  sweep:
    dir: ${paths.log_dir}/multirun/predict_${kneefm_run_id:}
