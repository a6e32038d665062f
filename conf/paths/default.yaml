root_dir: ${oc.env:KNEEFM_ROOT,.}  # relative to the working directory (Hydra does not chdir)
data_dir: ${oc.env:KNEEFM_DATA_DIR,${paths.root_dir}/data}
cache_dir: ${paths.data_dir}/cache
log_dir: ${paths.root_dir}/logs
output_dir: ${hydra:runtime.output_dir}
