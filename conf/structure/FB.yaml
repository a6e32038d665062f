name: FB
structures: [FB]
