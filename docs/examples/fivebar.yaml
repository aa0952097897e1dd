closed_loop: [['closedloop1_B', 'closedloop1_A']]
type: ['6d']
name_mot: ['mot2', 'mot1']
