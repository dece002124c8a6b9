enabled: false
uri: null
experiment: tcp
run_name: null
