name: sr1_paper
