root_dir: ${hydra:runtime.cwd}
data_dir: ${paths.root_dir}/data
output_dir: ${hydra:runtime.output_dir}
reports_dir: ${paths.root_dir}/reports
