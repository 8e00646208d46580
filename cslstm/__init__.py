"""CS-LSTM trajectory prediction (Deo & Trivedi, CVPRW 2018): model, training, evaluation, export."""
