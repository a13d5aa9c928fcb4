name: r1_paper
