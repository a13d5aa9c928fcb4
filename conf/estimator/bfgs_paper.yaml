name: bfgs_paper
