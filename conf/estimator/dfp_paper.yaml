name: dfp_paper
