# Every path is defined once, here. Relative paths are taken from the working directory.
output_root: ${oc.env:RODEXP_OUTPUT_DIR,outputs}
cache_dir: ${.output_root}/cache
