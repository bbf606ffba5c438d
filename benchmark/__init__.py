"""railbench benchmark: methods, study runner, results and the command line."""
