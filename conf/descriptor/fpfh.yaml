name: fpfh
params: {}
